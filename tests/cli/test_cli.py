"""The command line, run in-process through the same entry point as the console script."""

import cv2
import pytest

from cfkit import __version__
from cfkit.cli import main


def run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_version(capsys):
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.strip() == f"cfkit {__version__}"


def test_a_command_started_with_sigint_ignored_still_stops_on_ctrl_c(capsys):
    import signal

    # As a background job of a shell script starts; the Ctrl-C tests run their cfkit processes so too.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        code, _, _ = run(capsys, "--version")
        assert code == 0 and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)


def all_commands():
    """Every command path of the CLI, found by walking Typer's command tree (new commands are covered too)."""
    import typer

    from cfkit.cli import app

    paths = []

    def walk(command, path):
        paths.append(path)
        for name, sub in getattr(command, "commands", {}).items():
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), [])
    return paths


@pytest.mark.parametrize("command", all_commands(), ids=lambda c: " ".join(c) or "cfkit")
def test_every_command_help_shows_an_example(capsys, command):
    code, out, _ = run(capsys, *command, "--help")
    assert code == 0
    assert "Example: cfkit" in out


def test_sim_envs_prints_one_name_per_line(capsys):
    code, out, _ = run(capsys, "sim", "envs")
    assert code == 0 and out.split() == ["mocap-lab", "office", "warehouse"]


def test_preview_writes_an_annotated_sheet(capsys, tmp_path):
    path = tmp_path / "sheet.png"
    code, out, _ = run(capsys, "sim", "preview", "--env", "office", "--seed", "2", "--count", "4", "--out",
                       str(path), "--annotate")
    assert code == 0 and "wrote" in out
    sheet = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert sheet.shape[0] > 2 * 320 and sheet.shape[1] > 2 * 320  # 2x2 tiles


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "moon"], "unknown environment"),
        (["--count", "0"], "--count must be between"),
        (["--count", "many"], "Invalid value for '--count'"),
        (["--out", "/nonexistent-dir/x.png"], "does not exist"),
        (["--out", "sheet.bmpx"], "expected a file ending in"),
    ],
)
def test_preview_bad_input_is_one_line_and_exit_2(capsys, tmp_path, args, message):
    if "--out" not in args:
        args = [*args, "--out", str(tmp_path / "x.png")]
    code, _out, err = run(capsys, "sim", "preview", *args)
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_demo_runs_the_whole_pipeline_and_refuses_to_overwrite(capsys, tmp_path):
    from cfkit.dataset.format import open_dataset
    from cfkit.io.recording_reader import open_recording
    from cfkit.learn.run import read_eval
    from cfkit.pipeline import DEMO_SEQUENCES

    out_dir = tmp_path / "demo"
    # Short flights: the test's bound.
    code, out, err = run(capsys, "demo", "--out", str(out_dir), "--flight", "2", "--track", "6")
    assert code == 0, (err, out[-3000:])  # what stopped it, in the failure report
    assert sorted(p.name for p in out_dir.iterdir()) == [
        "data", "deploy", "flight.coverage.png", "flight.mcap", "flight.rrd", "preview-mocap-lab.png",
        "preview-office.png", "preview-warehouse.png", "recordings", "runs", "track"]
    assert len(list((out_dir / "recordings").glob("seq-*.mcap"))) == DEMO_SEQUENCES
    flight = open_recording(out_dir / "flight.mcap")
    assert flight.clean and flight.metadata()["cfkit.flight"]["reason"] == "completed"
    assert "cfkit record --target udp://127.0.0.1:" in out
    # The dataset holds the generated recordings alone (the seed fixes them), not the live flight.
    assert len(open_dataset(out_dir / "data").manifest["sources"]) == DEMO_SEQUENCES
    assert "A smoke run of every stage, not a comparison" in out and "the paper's BAS" in out
    figures = {s: read_eval(out_dir / "runs" / s) for s in ("dummy", "bas", "ledp", "ub")}
    assert figures["ub"]["p30"] > figures["dummy"]["p30"]  # all labels beat a constant guess
    assert (out_dir / "deploy" / "model_int8.bin").is_file()
    tracking = open_recording(out_dir / "track" / "ground.mcap")
    assert tracking.clean and tracking.metadata()["cfkit.flight"]["reason"] == "completed"
    assert (out_dir / "track" / "tracking.png").is_file()
    assert "ground: sweep, ground (float)" in out and "position error on the plane mean" in out
    code, _, err = run(capsys, "demo", "--out", str(out_dir))
    assert code == 2 and "already exists" in err
    code, _, err = run(capsys, "demo", "--out", str(out_dir), "--force", "--track", "-1")
    assert code == 2 and "--track" in err and (out_dir / "flight.mcap").exists()  # checked before replacing


def test_ctrl_c_while_the_demo_trains_stops_both_trainings_with_one_line(tmp_path):
    import psutil

    from cfkit.learn.run import METRICS_FILE
    from tests.record.helpers import interrupt_cli

    out_dir = tmp_path / "demo"
    background, foreground = out_dir / "runs" / "ub" / METRICS_FILE, out_dir / "runs" / "bas" / METRICS_FILE
    workers: list[psutil.Process] = []  # the demo's child processes (the second trainer) once both train

    def both_training() -> bool:
        if not (background.is_file() and foreground.is_file()):
            return False
        demo = [p for p in psutil.process_iter(["cmdline"]) if str(out_dir) in " ".join(p.info["cmdline"] or ())]
        workers[:] = [child for p in demo for child in p.children(recursive=True)]
        return True

    code, _out, err = interrupt_cli(["demo", "--out", str(out_dir), "--flight", "0", "--track", "0"], both_training,
                                    timeout_s=120)
    assert code == 130, err
    assert err.strip().splitlines()[-1] == (f"cfkit: error: stopped while training; the runs finished so far are in "
                                            f"{out_dir / 'runs'}; `cfkit demo --out {out_dir} --force` starts again")
    assert "Traceback" not in err
    assert workers  # the second trainer ran beside the first
    _, alive = psutil.wait_procs(workers, timeout=30)  # it ends with the demo (the demo joins it before exiting)
    assert not alive, alive
