"""`cfkit demo`: the whole pipeline on the simulator (`cfkit.pipeline`), in one command; this module parses its
options and prints what the pipeline reports."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from cfkit.cli.common import prepare_output_dir
from cfkit.cli.defaults import option

if TYPE_CHECKING:
    from cfkit.learn.config import TrainConfig  # imports torch: not at CLI start-up


DEMO = "cfkit.pipeline:DemoConfig"


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit demo --out demo")(demo)


def demo(
    out: Path = option(DEMO, "out", "--out", help="Directory for everything the demo makes."),
    seed: int = option(DEMO, "seed", "--seed", help="Random seed."),
    force: bool = typer.Option(False, "--force", help="Replace the contents of an existing --out directory."),
    flight: float = option(DEMO, "flight_s", "--flight",
                           help="Length of the recording flight's plan, s (0: no flight)."),
    track: float = option(DEMO, "track_s", "--track", help="Length of the tracking flight's trajectory, s (0: none)."),
) -> None:
    """Run cfkit end to end on the simulator and write every result under --out.

    In order: a contact sheet of simulated AI-deck frames per room (preview-*.png); twelve short simulated
    recordings in the mocap lab with their coverage reports (recordings/); a recording flight with `cfkit record`
    against `cfkit sim serve` running in the background (flight.mcap); the dataset split from the simulated
    recordings, 96 x 96 (data/); DUMMY, BAS (the paper's: LED-P's batches with lambda = 0) and LED-P on 120
    labelled frames and UB on all of them, trained briefly and evaluated (runs/); the int8 export of the UB network
    (deploy/); the flight replayed in Rerun with its predictions (flight.rrd, with the viz extra); a tracking
    flight with `cfkit fly-track` and its `cfkit track-report` (track/). About three minutes on a 2-core AMD EPYC
    (Zen 3; 166-169 s in a fresh clone). The trainings are a smoke run (the same seed gives the same figures); the
    paper's comparison is benchmarks/paper_table.py.
    """
    from cfkit.pipeline import DemoConfig, run_demo

    config = DemoConfig(out=out, seed=seed, flight_s=flight, track_s=track)  # checked before replacing
    run_demo(replace(config, out=prepare_output_dir(out, force)), Printer())


class Printer:
    """The demo's `cfkit.pipeline.DemoReport` on the terminal: what each stage's own command prints."""

    def line(self, text: str) -> None:
        """Print a line."""
        typer.echo(text)

    @contextlib.contextmanager
    def progress(self, description: str) -> Iterator[Callable[[int, int | None], None]]:
        """A progress bar on stderr."""
        from cfkit.cli.common import progress

        with progress() as bar:
            task = bar.add_task(description, total=None)
            yield lambda done, total: bar.update(task, completed=done, total=total)

    @contextlib.contextmanager
    def flight(self, command: str) -> Iterator[Callable]:
        """The live figures of `cfkit record` or `cfkit fly-track`."""
        from cfkit.cli.flying import live_status, quiet_cflib, recording_table, tracking_table

        table = tracking_table if command == "cfkit fly-track" else recording_table
        with quiet_cflib(), live_status(table) as on_status:
            yield on_status

    def flown(self, result) -> None:
        """What `cfkit record` prints of the flight."""
        from cfkit.cli.flying import print_recording

        print_recording(result)

    def tracked(self, result) -> None:
        """What `cfkit fly-track` prints of the flight."""
        from cfkit.cli.flying import print_tracking

        print_tracking(result)

    def training(self, config: TrainConfig) -> contextlib.AbstractContextManager[Callable[[int, int, dict], None]]:
        """`cfkit train`'s progress bar."""
        from cfkit.cli.results import training_progress

        return training_progress(config)

    def trained(self, run: Path) -> None:
        """The line `cfkit train` ends with."""
        from cfkit.cli.results import trained_line

        typer.echo(trained_line(run))

    def evaluated(self, run: Path, split: str, decode: str, figures: dict) -> None:
        """`cfkit eval`'s table."""
        from cfkit.cli.results import print_evaluation

        print_evaluation(run, split, decode, figures)

    def exported(self, result, out: Path) -> None:
        """What `cfkit export` prints."""
        from cfkit.cli.results import print_export

        print_export(result, out)

    def replayed(self, stats, save: Path) -> None:
        """What `cfkit replay --save` prints."""
        from cfkit.viz.replay import describe

        typer.echo(describe(stats))
        typer.echo(f"wrote {save} (open it with: rerun {save})")
