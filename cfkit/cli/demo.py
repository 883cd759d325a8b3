"""`cfkit demo`: the whole pipeline on the simulator, in one command."""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Callable, Iterator
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from cfkit.cli.common import prepare_output_dir
from cfkit.errors import CfkitError, ConfigError, Interrupted

if TYPE_CHECKING:
    from cfkit.learn.config import TrainConfig  # imports torch: not at CLI start-up


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit demo --out demo")(demo)


def demo(
    out: Path = typer.Option(Path("demo"), "--out", help="Directory for everything the demo makes."),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
    force: bool = typer.Option(False, "--force", help="Replace the contents of an existing --out directory."),
    flight: float = typer.Option(10.0, "--flight", help="Length of the recording flight's plan, s (0: no flight)."),
    track: float = typer.Option(20.0, "--track", help="Length of the tracking flight's trajectory, s (0: none)."),
) -> None:
    """Run cfkit end to end on the simulator and write every result under --out.

    In order: a contact sheet of simulated AI-deck frames per room (preview-*.png); six short simulated
    recordings in the mocap lab with their coverage reports (recordings/); a recording flight with `cfkit record`
    against `cfkit sim serve` running in the background (flight.mcap); the dataset split, 96 x 96 (data/);
    DUMMY, BAS and LED-P on 120 labelled frames and UB on all of them, trained briefly and evaluated (runs/); the
    int8 export of the UB network (deploy/); the flight replayed in Rerun with its predictions (flight.rrd, with
    the viz extra); a tracking flight with `cfkit fly-track` and its `cfkit track-report` (track/). About three
    minutes on a laptop; the paper's comparison is benchmarks/paper_table.py.
    """
    import cv2

    from cfkit.cli.common import progress
    from cfkit.sim.environments import environment_names
    from cfkit.sim.generate import GenerateConfig, generate
    from cfkit.sim.preview import contact_sheet, render_previews

    if flight < 0 or track < 0:
        raise ConfigError(f"--flight and --track must be 0 (none) or a duration in seconds, got {flight} and {track}")
    out = prepare_output_dir(out, force)
    for name in environment_names():
        frames, notes = render_previews(name, seed, 16)
        path = out / f"preview-{name}.png"
        cv2.imwrite(str(path), contact_sheet(frames, notes))
        typer.echo(f"wrote {path}")
    # The tracking flight happens in the mocap lab: the networks learn that room.
    config = GenerateConfig(out=out / "recordings", sequences=6, duration_s=10.0, fps=8.0, seed=seed,
                            environments=(TRACK_ROOM,), distance_range_m=DEMO_DISTANCE_M, led_interval_s=(0.5, 2.0),
                            workers=2)
    with progress() as bar:
        task = bar.add_task(f"recording {config.sequences} simulated sequences", total=None)
        reports = generate(config, lambda done, total: bar.update(task, completed=done, total=total))
    for report in reports:
        typer.echo(f"wrote {report.path} ({report.frames} frames, {report.environment}, exposure {report.exposure}; "
                   f"target in view in {report.coverage['visible']}) and {report.coverage_png.name}")
    if flight > 0:
        fly(out / FLIGHT_FILE, seed, flight)
    tracker = learn(out, seed)
    if track > 0:
        fly_tracking(out / "track", tracker, seed, track)


TRACK_ROOM = "mocap-lab"
# The recordings' range and the tracking flight's start: close enough that at 96 px the drone shows its parts (the
# lit LED is dim beyond about 0.7 m: 1.2 times a white wall at 0.5 m, falling with the square of the distance).
DEMO_DISTANCE_M = (0.2, 0.7)
TRACK_DISTANCE_M = 0.45
FLIGHT_FILE = "flight.mcap"  # the recording flight; `cfkit record` makes its stem the sequence id
# (strategy, labelled frames or None for all, epochs): demo-sized, about two minutes of training in all. With 60
# labels (about 6 in each of LED-P's batches) LED-P stayed on the early loss plateau in most demos. BAS is the
# paper's: LED-P's batches and epochs with lambda = 0, so the two differ only in the pretext.
DEMO_LABELS = 120
DEMO_RUNS = (("dummy", DEMO_LABELS, 1), ("bas", DEMO_LABELS, 40), ("ledp", DEMO_LABELS, 40), ("ub", None, 60))
BACKGROUND_RUN = "ub"  # the longest training, in a second process while the others train here


def learn(out: Path, seed: int) -> Path:
    """Split everything recorded, train and evaluate each strategy briefly, export UB, replay the flight with it;
    returns the UB run (the network the tracking flight uses)."""
    import torch

    from cfkit.cli import export as export_cli
    from cfkit.cli.learn import evaluate, train_with_progress, trained_line
    from cfkit.dataset.build import build_dataset
    from cfkit.dataset.format import open_dataset, summary_lines
    from cfkit.dataset.recipe import SplitConfig
    from cfkit.learn.config import TrainConfig

    flight = out / FLIGHT_FILE
    flown = flight.exists()
    inputs = [out / "recordings"] + ([flight] if flown else [])
    data = out / "data"
    # The flight holds about as many frames as the six sequences together: in the test split it would leave the
    # networks a third of the frames to learn from (seeds 2, 3 and 9 drew it there, and UB's tracking flight flew
    # off into the geofence).
    build_dataset(inputs, SplitConfig(name="demo", labeled=240, size=96, test_fraction=0.25, seed=seed,
                                      train_sequences=(flight.stem,) if flown else ()), data)
    for line in summary_lines(open_dataset(data)):
        typer.echo(line)
    runs = out / "runs"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a 96-px network on small batches: more threads only contend
    configs = {strategy: TrainConfig(dataset=str(data), out=str(runs / strategy), strategy=strategy, labeled=labeled,
                                     epochs=epochs, seed=seed, device="cpu") for strategy, labeled, epochs in DEMO_RUNS}
    background = configs.pop(BACKGROUND_RUN)
    typer.echo(f"training {background.strategy} ({background.labeled or 'all'} labels, {background.epochs} epochs) "
               "in a second process meanwhile")
    try:
        with training_in_background(background) as trained:
            for config in configs.values():
                train_with_progress(config)
                evaluate(run=Path(config.out), dataset=data, split="test", decode="argmax")
            typer.echo(trained_line(trained()))
        evaluate(run=Path(background.out), dataset=data, split="test", decode="argmax")
    except (Interrupted, KeyboardInterrupt) as exc:  # the trainer's own advice, --resume, is not the demo's
        raise Interrupted(f"stopped while training; the runs finished so far are in {runs}; `cfkit demo --out "
                          f"{out} --force` starts again") from exc
    finally:
        torch.set_num_threads(threads)
    summarize(runs)
    export_cli.export(run=runs / "ub", out=out / "deploy", calib=data, qat_epochs=0, calib_frames=64, band_rows=1,
                      seed=seed, force=False)
    replay_flight(out, runs / "ub")
    return runs / "ub"


@contextlib.contextmanager
def training_in_background(config: TrainConfig) -> Iterator[Callable[[], Path]]:
    """Train `config` on one thread in a second (spawned: torch's thread pools do not survive fork) process.

    Yields a function that waits for the run and returns its directory, raising the training's own error.
    Leaving the block, however (Ctrl-C, an error), stops the process; it ignores Ctrl-C itself for that reason.
    """
    context = multiprocessing.get_context("spawn")
    receive, send = context.Pipe(duplex=False)
    worker = context.Process(target=_train_one_thread, args=(config, send), daemon=True)
    worker.start()
    send.close()  # the worker holds the only sending end: its exit without a result reads as EOF

    def result() -> Path:
        try:
            outcome = receive.recv()
        except EOFError:
            worker.join()
            raise CfkitError(f"the training of {config.out} in a second process ended without a result (exit code "
                             f"{worker.exitcode})") from None
        if isinstance(outcome, CfkitError):
            raise outcome
        return outcome

    try:
        yield result
    finally:
        if worker.is_alive():
            worker.terminate()
        worker.join()
        receive.close()


def _train_one_thread(config: TrainConfig, send: Connection) -> None:
    import signal

    import torch

    from cfkit.learn.train import train as run_training

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    try:
        send.send(run_training(config))
    except CfkitError as exc:  # pickles as itself (cfkit.errors)
        send.send(exc)


def summarize(runs: Path) -> None:
    """One line per run: P30 and the median error on the test split, and which runs stalled."""
    from cfkit.learn.run import read_eval
    from cfkit.learn.train import run_stalled

    typer.echo(f"demo runs on the test split (P30, median error; {DEMO_LABELS} labelled frames but UB, which has them "
               "all):")
    for strategy, labeled, epochs in DEMO_RUNS:
        figures = read_eval(runs / strategy)
        every = figures.get("all", figures)
        # Such a run spent part of its epochs on the plateau (its warning says so): not the strategy's reach.
        mark = " (plateau: see its warning above)" if run_stalled(runs / strategy) else ""
        typer.echo(f"  {strategy:<6} {labeled or 'all'!s:>4} labels, {epochs:>3} epochs: P30 {every['p30']:.1%}, "
                   f"median error {every['median_error_px']:.1f} px{mark}")
    typer.echo("  (bas is the paper's BAS: LED-P's batches with lambda = 0; one seed on a few hundred frames is a "
               "smoke run, the paper's comparison is benchmarks/paper_table.py)")


def fly_tracking(out: Path, run: Path, seed: int, duration_s: float) -> None:
    """`cfkit fly-track` with `run` against the simulator (in this process, over UDP, TCP and sim://), then
    `cfkit track-report` on it."""
    from cfkit.cli.record import live_status, quiet_cflib
    from cfkit.cli.track import report, status_table
    from cfkit.sim.serve import ServeConfig, serve
    from cfkit.track.config import TrackConfig
    from cfkit.track.fly_track import fly_track
    from cfkit.track.report import track_report

    out.mkdir()
    path = out / "ground.mcap"
    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, env=TRACK_ROOM, seed=seed, fps=15.0,
                           inprocess=False)) as sim:
        typer.echo(f"tracking flight: cfkit fly-track --target {sim.crazyflies['target']} --observer "
                   f"{sim.crazyflies['observer']} --camera {sim.camera} --mocap {sim.mocap} --model {run} "
                   f"--trajectory sweep --duration {duration_s:g} --out {path}")
        config = TrackConfig(target=sim.crazyflies["target"], observer=sim.crazyflies["observer"], camera=sim.camera,
                             mocap=sim.mocap, out=path, model=run, trajectory="sweep", duration_s=duration_s,
                             period_s=12.0, amplitude_y_m=0.25, amplitude_z_m=0.15, distance_m=TRACK_DISTANCE_M,
                             seed=seed)
        with quiet_cflib(), live_status(status_table) as on_status:
            result = fly_track(config, on_status=on_status)
    report(result)
    figures = track_report([path], out / "tracking.png")
    for line in figures.lines:
        typer.echo(line)
    typer.echo(f"wrote {figures.plot}")


def replay_flight(out: Path, model: Path) -> None:
    """The flight in Rerun with the model's predictions, if rerun-sdk is installed (the viz extra)."""
    import importlib.util

    if not (out / FLIGHT_FILE).exists():
        return
    if importlib.util.find_spec("rerun") is None:
        typer.echo("skipped the Rerun replay: install the viz extra (pip install 'cfkit[viz]')")
        return
    from cfkit.cli.viz import replay

    replay(recording=out / FLIGHT_FILE, model=model, save=out / "flight.rrd", serve=False, port=9090,
           grpc_port=9876, batch=32)


def fly(path: Path, seed: int, duration_s: float = 10.0) -> None:
    """`cfkit record` against `cfkit sim serve` (in this process, on free ports, over UDP, TCP and sim://)."""
    from cfkit.cli.record import live_status, quiet_cflib, report
    from cfkit.record.config import RecordConfig
    from cfkit.record.record import record
    from cfkit.sim.serve import ServeConfig, serve

    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, env=TRACK_ROOM, seed=seed, fps=15.0,
                           inprocess=False)) as sim:
        typer.echo(f"flying against the simulator: {sim.record_command(str(path))} --duration {duration_s:g}")
        config = RecordConfig(target=sim.crazyflies["target"], observer=sim.crazyflies["observer"],
                              camera=sim.camera, mocap=sim.mocap, out=path, duration_s=duration_s, seed=seed)
        with quiet_cflib(), live_status() as on_status:
            result = record(config, on_status=on_status)
    report(result)
