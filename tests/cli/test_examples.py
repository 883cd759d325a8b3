"""Every command example in the README and in every `--help` runs as written, in order, in one directory.

The examples are read where a user reads them: the README's fenced `bash` blocks and each command's help epilog
(`Example: cfkit ...`). They run in a temporary directory holding the repository's `datasets/` (the recipes),
the README's in its order, then the help pages' in the pipeline's order (`PIPELINE`), each once. An example
fails the test when the real parser rejects it, when it names an input path that neither the repository nor
an earlier example provides, when it exits non-zero, or when it does not write the outputs it names.

What is scaled down, and why (`TINY`: the command, a pattern of its example, what replaces it):

| command | as written | here | why |
|---|---|---|---|
| `sim preview` | `--count 16` | `--count 2` | rendering |
| `sim generate` | 24 sequences of 20 s at 8 fps, 2 workers | 2 of 4 s at 4 fps, 1 worker | seconds; two rooms |
| `sim synthetic` | 800 frames, 2 workers | 16, 1 worker | rendering |
| `sim multi` | 200 frames | 8 | rendering |
| `split` | the recipe's 1000 labelled frames | `--labeled 8` | the tiny set has 16 training frames |
| `train` | `--epochs 40` | `--epochs 1` | |
| `export` | `--qat-epochs 2` | `--qat-epochs 0` | fine-tuning is most of its time |
| `replay` | `--serve` | (the default `REC.rrd`) | serving lasts until Ctrl-C |

Parsed and checked, not run (`PARSE_ONLY`): `demo` (minutes), `sim serve` (serves until Ctrl-C), `record` (its
example flies real drones), `fly-track` (30 s of real-time flight; `tests/track/test_fly_track.py` flies it),
`console` (its example reads a real serial port; `tests/deploy/test_console.py` reads a simulated one) and
`sweep` (hours of training; `tests/sweep/test_sweep.py` runs tiny grids); their outputs count as produced, and
an example that reads one of them (`track-report`, `report`) is parsed and checked
too. A file a user brings (`USER_FILES`: the cut-off recording `cfkit recover` repairs, the CLIP weights folder
`train --strategy clip` reads, here a tiny random encoder) is made from an earlier example's output.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer

from cfkit.cli import app, main
from tests.fakes.clip import save_tiny_clip

ROOT = Path(__file__).resolve().parents[2]

# The order in which the help pages' examples run: every command, where it stands in the pipeline.
PIPELINE = ("sim envs", "sim preview", "sim generate", "sim synthetic", "sim multi", "sim serve", "demo", "record",
            "info", "recover", "split", "train", "eval", "sweep", "report", "viz dataset", "viz run", "replay",
            "export", "fly-track", "console", "track-report")
PARSE_ONLY = {"demo", "sim serve", "record", "fly-track", "console", "sweep"}
TINY = {
    "sim preview": [(r"--count \d+", "--count 2")],
    "sim generate": [(r"--sequences \d+", "--sequences 2"), (r"--duration \d+", "--duration 4"),
                     (r"--fps \d+", "--fps 4"), (r"--workers \d+", "--workers 1")],
    "sim synthetic": [(r"--count \d+", "--count 16"), (r"--workers \d+", "--workers 1")],
    "sim multi": [(r"--count \d+", "--count 8")],
    "split": [(r"$", " --labeled 8")],
    "train": [(r"--epochs \d+", "--epochs 1")],
    "export": [(r"--qat-epochs \d+", "--qat-epochs 0")],
    "replay": [(r" --serve\b", "")],
}
OUTPUTS = {"out", "save", "plot", "json_out", "destination"}  # the parameters that name what a command writes


def cut_off(source: Path, destination: Path) -> None:
    """A recording cut off mid-file, as a crash leaves it."""
    data = source.read_bytes()
    destination.write_bytes(data[: len(data) // 2])


def tiny_clip(source: Path, destination: Path) -> None:
    """A CLIP weights folder as a download lays it out, of a tiny randomly initialised encoder."""
    save_tiny_clip(destination)


USER_FILES = {Path("crashed.mcap"): (Path("recordings/sim-mini/seq-0000.mcap"), cut_off),
              Path("weights/clip-vit-b32"): (Path("datasets"), tiny_clip)}


def readme_examples() -> list[str]:
    """The `cfkit ...` commands of the README's fenced bash blocks, continuation lines joined, comments dropped."""
    examples = []
    for block in re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), re.S):
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                words = shlex.split(part, comments=True)
                if words and Path(words[0]).name == "cfkit":
                    examples.append(shlex.join(["cfkit", *words[1:]]))
    return examples


def commands() -> dict[str, object]:
    """Every command and group of the CLI by its path (`sim generate`; "" for `cfkit` itself)."""
    found = {}

    def walk(command, path: str) -> None:
        found[path] = command
        for name, sub in getattr(command, "commands", {}).items():
            walk(sub, f"{path} {name}".strip())

    walk(typer.main.get_command(app), "")
    return found


def epilog_examples(epilog: str | None) -> list[str]:
    """The commands of a help epilog: `cfkit ...` up to the end of its line or a two-space `(comment)`."""
    examples = []
    for line in (epilog or "").splitlines():
        match = re.search(r"\bcfkit\s.*", line)
        if match:
            examples.append(re.split(r"\s{2,}\(", match.group(0))[0].strip())
    return examples


def help_examples() -> list[str]:
    """Every help page's examples, in the pipeline's order."""
    examples = [example for command in commands().values() for example in epilog_examples(command.epilog)]
    return sorted(examples, key=lambda example: PIPELINE.index(stage(shlex.split(example))))


def stage(words: list[str]) -> str:
    """The command an example runs (`sim generate`)."""
    return " ".join(words[1:3]) if words[1] in ("sim", "viz") else words[1]


def parse(words: list[str]) -> dict[str, list[Path]]:
    """The example through the real parser: its input and output paths, as given on its command line."""
    command, rest = typer.main.get_command(app), words[1:]
    while rest and rest[0] in getattr(command, "commands", {}):
        command, rest = command.commands[rest[0]], rest[1:]
    try:
        ctx = command.make_context(" ".join(words[: len(words) - len(rest)]), list(rest))
    except typer.TyperException as exc:
        pytest.fail(f"{shlex.join(words)}: the parser rejects it: {exc.format_message()}")
    paths: dict[str, list[Path]] = {"in": [], "out": []}
    for name, value in ctx.params.items():
        if ctx.get_parameter_source(name).name != "COMMANDLINE":
            continue
        for item in value if isinstance(value, list | tuple) else [value]:
            if isinstance(item, Path):
                paths["out" if name in OUTPUTS else "in"].append(item)
    return paths


def test_every_command_has_an_example_and_a_place_in_the_pipeline():
    leaves = {path for path, command in commands().items() if not hasattr(command, "commands")}
    assert leaves == set(PIPELINE)
    assert all(epilog_examples(commands()[path].epilog) for path in leaves)
    assert len(readme_examples()) >= 8


def test_every_example_runs_as_written(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "datasets").symlink_to(ROOT / "datasets")
    (tmp_path / "experiments").symlink_to(ROOT / "experiments")
    virtual: set[Path] = set()  # what the parse-only examples would have written
    done: set[tuple[str, ...]] = set()
    used: set[str] = set()

    def available(path: Path) -> bool:
        return path.exists() or any(path == v or v in path.parents for v in virtual)

    for example in [*readme_examples(), *help_examples()]:
        words = shlex.split(example)
        name = stage(words)
        for pattern, replacement in TINY.get(name, []) if name not in PARSE_ONLY else []:
            if re.search(pattern, example):
                used.add(pattern)
                example = re.sub(pattern, replacement, example, count=1)
        words = shlex.split(example)
        if tuple(words) in done:
            continue
        done.add(tuple(words))
        paths = parse(words)
        for path in paths["in"]:
            if path in USER_FILES and not path.exists():
                source, make = USER_FILES[path]
                assert source.exists(), f"{example}: {path} is made from {source}, which no earlier example wrote"
                make(source, path)
            assert available(path), f"{example}: {path} is neither in the repository nor written by an earlier example"
        if name in PARSE_ONLY or any(not p.exists() for p in paths["in"]):
            virtual.update(paths["out"])
            continue
        code = main(words[1:])
        _, err = capsys.readouterr()
        assert code == 0, f"{example}: exit code {code}\n{err}"
        for path in paths["out"]:
            assert path.exists(), f"{example}: did not write {path}"
    stale = {pattern for patterns in TINY.values() for pattern, _ in patterns} - used
    assert not stale, f"TINY patterns that no example has any more: {stale}"
