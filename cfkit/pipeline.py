"""The demo's pipeline: cfkit end to end on the simulator, stage by stage through the library (previews,
simulated recordings, a recording flight, the dataset of the simulated recordings, four trainings and their
evaluation, the int8 export, the flight's replay, a tracking flight and its report). It owns the demo's recipe
(`DEMO_RUNS` and the rooms, ranges and sizes), the second training process (`training_in_background`) and the
thread setting of its trainings; what it tells the user goes through a `DemoReport`, which `cfkit demo` prints.

Heavy modules (torch, cv2, the simulator) are imported by the stages that use them, not with this module.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from cfkit.errors import CfkitError, ConfigError, Interrupted
from cfkit.text import plural

if TYPE_CHECKING:
    from cfkit.learn.config import TrainConfig

TRACK_ROOM = "mocap-lab"  # the tracking flight's room: the networks learn that room
# The recordings' range and the tracking flight's start: close enough that at 96 px the drone shows its parts (the
# lit LED is dim beyond about 0.7 m: 1.2 times a white wall at 0.5 m, falling with the square of the distance).
DEMO_DISTANCE_M = (0.2, 0.7)
TRACK_DISTANCE_M = 0.45
FLIGHT_FILE = "flight.mcap"  # the recording flight; `cfkit record` makes its stem the sequence id
TRACK_DIR = "track"
# The dataset is split from the generated recordings alone, which the seed fixes frame for frame (the flight, timed
# by the live link, differs from run to run): the same seed gives the same trainings' figures on the same machine.
DEMO_SEQUENCES = 12
# (strategy, labelled frames or None for all, epochs) of each demo training: demo-sized, about two minutes of
# training in all; with fewer labels LED-P's batches hold too few to leave the early loss plateau, and with fewer
# epochs the networks stay on it (the tracking flight then loses the target).
DEMO_LABELS = 120
DEMO_RUNS = (("dummy", DEMO_LABELS, 1), ("bas", DEMO_LABELS, 40), ("ledp", DEMO_LABELS, 40), ("ub", None, 60))
BACKGROUND_RUN = "ub"  # the longest training, in a second process while the others train here


@dataclass(frozen=True)
class DemoConfig:
    """Options of `cfkit demo`.

    Attributes:
        out: directory for everything the demo makes (prepared and empty when `run_demo` starts).
        seed: random seed of every stage.
        flight_s: length of the recording flight's plan, s (0: no flight).
        track_s: length of the tracking flight's trajectory, s (0: none).
    """

    out: str | Path = "demo"
    seed: int = 0
    flight_s: float = 10.0
    track_s: float = 20.0

    def __post_init__(self) -> None:
        if self.flight_s < 0 or self.track_s < 0:
            raise ConfigError(f"--flight and --track must be 0 (none) or a duration in seconds, got {self.flight_s:g} "
                              f"and {self.track_s:g}")


class DemoReport(Protocol):
    """What the demo tells its user at each stage (`cfkit demo` prints it)."""

    def line(self, text: str) -> None:
        """A line of output."""

    def progress(self, description: str) -> AbstractContextManager[Callable[[int, int | None], None]]:
        """A progress display while a stage runs; yields its `(done, total)` callback."""

    def flight(self, command: str) -> AbstractContextManager[Callable]:
        """The live figures of a flight (`command`: `cfkit record` or `cfkit fly-track`); yields `on_status`."""

    def flown(self, result) -> None:
        """The recording flight's result (raises the error of an early end)."""

    def tracked(self, result) -> None:
        """The tracking flight's result (raises the error of an early end)."""

    def training(self, config: TrainConfig) -> AbstractContextManager[Callable[[int, int, dict], None]]:
        """A progress display while `config` trains here; yields the `on_batch` callback."""

    def trained(self, run: Path) -> None:
        """A training finished."""

    def evaluated(self, run: Path, split: str, decode: str, figures: dict) -> None:
        """A run's eval figures on a split."""

    def exported(self, result, out: Path) -> None:
        """The export's result (`cfkit.deploy.export.ExportResult`)."""

    def replayed(self, stats, save: Path) -> None:
        """The replay's figures (`cfkit.viz.replay.ReplayStats`) and the file written."""


def run_demo(config: DemoConfig, report: DemoReport) -> None:
    """Every stage into the prepared, empty directory `config.out` (a flight of length 0 is skipped)."""
    out, seed = Path(config.out), config.seed
    write_previews(out, seed, report)
    simulate_recordings(out, seed, report)
    if config.flight_s > 0:
        fly(out / FLIGHT_FILE, seed, config.flight_s, report)
    tracker = learn(out, seed, report)
    if config.track_s > 0:
        fly_tracking(out / TRACK_DIR, tracker, seed, config.track_s, report)


def write_previews(out: Path, seed: int, report: DemoReport) -> None:
    """A contact sheet of simulated AI-deck frames per room (`preview-<room>.png`)."""
    import cv2

    from cfkit.sim.environments import environment_names
    from cfkit.sim.preview import contact_sheet, render_previews

    for name in environment_names():
        frames, notes = render_previews(name, seed, 16)
        path = out / f"preview-{name}.png"
        cv2.imwrite(str(path), contact_sheet(frames, notes))
        report.line(f"wrote {path}")


def simulate_recordings(out: Path, seed: int, report: DemoReport) -> None:
    """`DEMO_SEQUENCES` short simulated recordings in the tracking room with their coverage reports
    (`recordings/`)."""
    from cfkit.record.generate import GenerateConfig, generate

    config = GenerateConfig(out=out / "recordings", sequences=DEMO_SEQUENCES, duration_s=10.0, fps=8.0, seed=seed,
                            environments=(TRACK_ROOM,), distance_range_m=DEMO_DISTANCE_M, led_interval_s=(0.5, 2.0),
                            workers=2)
    with report.progress(f"recording {config.sequences} simulated sequences") as on_progress:
        reports = generate(config, on_progress)
    for done in reports:
        report.line(f"wrote {done.path} ({done.frames} frames, {done.environment}, exposure {done.exposure}; "
                    f"target in view in {done.coverage['visible']}) and {done.coverage_png.name}")


def fly(path: Path, seed: int, duration_s: float, report: DemoReport) -> None:
    """`cfkit record` against `cfkit sim serve` (in this process, on free ports, over UDP, TCP and sim://)."""
    from cfkit.record.config import RecordConfig
    from cfkit.record.record import record
    from cfkit.sim.serve import ServeConfig, serve

    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, env=TRACK_ROOM, seed=seed, fps=15.0,
                           inprocess=False)) as sim:
        report.line(f"flying against the simulator: {sim.record_command(str(path))} --duration {duration_s:g}")
        config = RecordConfig(target=sim.crazyflies["target"], observer=sim.crazyflies["observer"],
                              camera=sim.camera, mocap=sim.mocap, out=path, duration_s=duration_s, seed=seed)
        with report.flight("cfkit record") as on_status:
            result = record(config, on_status=on_status)
    report.flown(result)


def learn(out: Path, seed: int, report: DemoReport) -> Path:
    """Split the simulated recordings, train and evaluate each strategy briefly, export UB, replay the flight with
    it; returns the UB run (the network the tracking flight uses)."""
    from cfkit.dataset.build import build_dataset
    from cfkit.dataset.format import open_dataset, summary_lines
    from cfkit.dataset.recipe import SplitConfig
    from cfkit.learn.config import TrainConfig
    from cfkit.learn.runtime import torch_threads

    data = out / "data"
    build_dataset([out / "recordings"], SplitConfig(name="demo", labeled=240, size=96, test_fraction=0.25, seed=seed),
                  data)
    for line in summary_lines(open_dataset(data)):
        report.line(line)
    runs = out / "runs"
    configs = {strategy: TrainConfig(dataset=str(data), out=str(runs / strategy), strategy=strategy, labeled=labeled,
                                     epochs=epochs, seed=seed, device="cpu") for strategy, labeled, epochs in DEMO_RUNS}
    background = configs.pop(BACKGROUND_RUN)
    report.line(f"training {background.strategy} ({background.labeled or 'all'} labels, "
                f"{plural(background.epochs, 'epoch')}) "
                "in a second process meanwhile")
    with torch_threads(1):  # a 96-px network on small batches gains nothing from more threads
        try:
            with training_in_background(background) as trained:
                for config in configs.values():
                    report.trained(_train_here(config, report))
                    _evaluate(Path(config.out), data, report)
                report.trained(trained())
            _evaluate(Path(background.out), data, report)
        except (Interrupted, KeyboardInterrupt) as exc:  # the trainer's own advice, --resume, is not the demo's
            raise Interrupted(f"stopped while training; the runs finished so far are in {runs}; `cfkit demo --out "
                              f"{out} --force` starts again") from exc
    for line in summary_lines_of(runs):
        report.line(line)
    export(runs / BACKGROUND_RUN, out / "deploy", data, seed, report)
    replay_flight(out, runs / BACKGROUND_RUN, report)
    return runs / BACKGROUND_RUN


def _train_here(config: TrainConfig, report: DemoReport) -> Path:
    from cfkit.learn.train import train

    with report.training(config) as on_batch:
        return train(config, on_batch=on_batch)


def _evaluate(run: Path, data: Path, report: DemoReport) -> None:
    from cfkit.learn.evaluate import evaluate

    report.evaluated(run, "test", "argmax", evaluate(run, data, "test", "argmax"))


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

    from cfkit.learn.train import train

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    try:
        send.send(train(config))
    except CfkitError as exc:  # pickles as itself (cfkit.errors)
        send.send(exc)


def summary_lines_of(runs: Path) -> list[str]:
    """One line per demo run: P30 and the median error on the test split, and which runs stalled."""
    from cfkit.learn.run import read_eval
    from cfkit.learn.train import run_stalled

    lines = [f"demo runs on the test split Q (P30, median error; {DEMO_LABELS} labelled frames but UB, which has "
             "them all):"]
    for strategy, labeled, epochs in DEMO_RUNS:
        figures = read_eval(runs / strategy)
        every = figures.get("all", figures)
        # Such a run spent part of its epochs on the plateau (its warning says so): not the strategy's reach.
        mark = " (plateau: see its warning above)" if run_stalled(runs / strategy) else ""
        lines.append(f"  {strategy:<6} {labeled or 'all'!s:>4} labels, {plural(epochs, 'epoch'):>9}: "
                     f"P30 {every['p30']:.1%}, median error {every['median_error_px']:.1f} px{mark}")
    lines += ["  A smoke run of every stage, not a comparison: one seed, a few hundred frames, brief trainings.",
              "  The same seed gives the same figures on the same machine. bas is the paper's BAS (LED-P's batches",
              "  with lambda = 0). The comparison, paired over ten replicas with confidence intervals, is",
              "  benchmarks/paper_table.py (the same runs: cfkit sweep experiments/table1-sim-mini.yaml, then",
              "  cfkit report); its measured result is in datasets/sim-mini.md."]
    return lines


def export(run: Path, out: Path, data: Path, seed: int, report: DemoReport) -> None:
    """The int8 export of `run` into the new directory `out` (post-training quantization on 64 frames)."""
    from cfkit.deploy.export import ExportConfig, export_run, open_inputs

    config = ExportConfig(run_dir=run, out_dir=out, calib=data, qat_epochs=0, calib_frames=64, band_rows=1, seed=seed)
    inputs = open_inputs(config)
    out.mkdir()
    report.exported(export_run(config, inputs), out)


def replay_flight(out: Path, model: Path, report: DemoReport) -> None:
    """The flight in Rerun with the model's predictions (`flight.rrd`), if rerun-sdk is installed (the viz
    extra)."""
    import importlib.util

    recording = out / FLIGHT_FILE
    if not recording.exists():
        return
    if importlib.util.find_spec("rerun") is None:
        report.line("skipped the Rerun replay: install the viz extra (pip install 'cfkit[viz]')")
        return
    from cfkit.learn.run import load_trained
    from cfkit.viz.blueprint import recording_blueprint
    from cfkit.viz.output import ViewerOutput
    from cfkit.viz.replay import check_replayable, replay_recording

    trained = load_trained(model)
    check_replayable(recording, trained)
    save = out / "flight.rrd"
    with ViewerOutput(save, serve=False, blueprint=recording_blueprint(model=True)) as output:
        with report.progress(f"replaying {recording.name}") as on_progress:
            stats = replay_recording(recording, output.rec, model=trained, batch_frames=32, on_progress=on_progress)
        output.finish()
        report.replayed(stats, save)


def fly_tracking(out: Path, run: Path, seed: int, duration_s: float, report: DemoReport) -> None:
    """`cfkit fly-track` with `run` against the simulator (in this process, over UDP, TCP and sim://), then
    `cfkit track-report` on it."""
    from cfkit.sim.serve import ServeConfig, serve
    from cfkit.track.config import TrackConfig
    from cfkit.track.fly_track import fly_track
    from cfkit.track.report import track_report

    out.mkdir()
    path = out / "ground.mcap"
    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, env=TRACK_ROOM, seed=seed, fps=15.0,
                           inprocess=False)) as sim:
        report.line(f"tracking flight: cfkit fly-track --target {sim.crazyflies['target']} --observer "
                    f"{sim.crazyflies['observer']} --camera {sim.camera} --mocap {sim.mocap} --model {run} "
                    f"--trajectory sweep --duration {duration_s:g} --out {path}")
        config = TrackConfig(target=sim.crazyflies["target"], observer=sim.crazyflies["observer"], camera=sim.camera,
                             mocap=sim.mocap, out=path, model=run, trajectory="sweep", duration_s=duration_s,
                             period_s=12.0, amplitude_y_m=0.25, amplitude_z_m=0.15, distance_m=TRACK_DISTANCE_M,
                             seed=seed)
        with report.flight("cfkit fly-track") as on_status:
            result = fly_track(config, on_status=on_status)
    report.tracked(result)
    figures = track_report([path], out / "tracking.png")
    for line in figures.lines:
        report.line(line)
    report.line(f"wrote {figures.plot}")
