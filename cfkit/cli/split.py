"""`cfkit split`: recordings to the labelled, unlabelled and test sets."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli import completion
from cfkit.cli.defaults import option


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit split recordings/sim-mini --recipe datasets/sim-mini.yaml "
                       "--out data/sim-mini\n\n"
                       "Example: cfkit split recordings/sim-mini --recipe datasets/sim-mini.yaml "
                       "--test-environment office --out data/sim-mini-office  (Q: the office room)")(split)


def split(
    inputs: list[Path] = typer.Argument(None, help="Recordings (.mcap) or directories of them."),
    recipe: Path = typer.Option(None, "--recipe", help="Recipe YAML (see datasets/); options below override it."),
    out: Path = typer.Option(None, "--out", help="Dataset directory to write."),
    labeled: int = typer.Option(None, "--labeled", help="Frames with position labels in T_l."),
    test_fraction: float = typer.Option(None, "--test-fraction", help="Share of sequences held out as Q."),
    test_environment: str = typer.Option(None, "--test-environment", autocompletion=completion.environments,
                                         help="Hold out this room: every sequence recorded in it is Q, T_l and T_u "
                                         "come from the other rooms (--test-fraction is then unused)."),
    size: int = typer.Option(None, "--size", help="Resize frames to SIZE x SIZE px (multiple of 8)."),
    seed: int = typer.Option(None, "--seed", help="Seed of the partition."),
    force: bool = option("cfkit.dataset.build:build_dataset", "force", "--force", help="Replace an existing --out "
                         "directory."),
    summary: Path = typer.Option(None, "--summary", help="Only print the counts of an existing dataset directory."),
) -> None:
    """Build a dataset directory (T_l, T_u, Q) from recordings.

    Label every frame from the recorded poses and LED commands, partition by sequence into T_l (few
    position-labelled frames), T_u (the other training frames) and Q (held-out sequences), and write the
    dataset directory (images.npy, labels.npz, manifest.json, coverage.png)."""
    from cfkit.cli.common import dataset_lines
    from cfkit.errors import ConfigError

    if summary is not None:
        for line in dataset_lines(summary):
            typer.echo(line)
        return
    from cfkit.cli.common import progress
    from cfkit.dataset.build import build_dataset
    from cfkit.dataset.recipe import SplitConfig, load_recipe

    if not inputs:
        raise ConfigError("give the recordings (files or directories) to split, or --summary DIR")
    if out is None:
        raise ConfigError("--out DIR is required")
    config = load_recipe(recipe) if recipe else SplitConfig(name=out.name)
    config = config.override(labeled=labeled, test_fraction=test_fraction, test_environment=test_environment,
                             size=size, seed=seed)
    with progress() as bar:
        task = bar.add_task("labelling recordings", total=None)
        result = build_dataset(inputs, config, out, force, lambda done, total: bar.update(task, completed=done,
                                                                                          total=total))
    for line in dataset_lines(result.path):
        typer.echo(line)
    frames = result.manifest["frames"]
    typer.echo(f"wrote {result.path} in {result.seconds:.1f} s ({frames / result.seconds:.0f} frames/s)")
