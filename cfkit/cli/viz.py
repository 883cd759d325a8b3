"""`cfkit replay` and `cfkit viz dataset|run`: look at recordings, datasets and runs in Rerun."""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer

from cfkit.cli.defaults import library_constant, option, port_option

viz_app = typer.Typer(
    help="Look at datasets and training runs in Rerun (saved as .rrd, or served on 127.0.0.1).",
    epilog="Example: cfkit viz dataset data/sim-mini --split Q",
    no_args_is_help=True,
    rich_markup_mode="rich",
)


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit replay recordings/sim-mini/seq-0000.mcap --model runs/led-p-30 --serve")(replay)
    app.add_typer(viz_app, name="viz")


OUTPUT = "cfkit.viz.output:ViewerOutput"
SPLITS_HELP = library_constant("cfkit.dataset.splits:SPLITS_HELP")
_SAVE_HELP = ("Write the Rerun recording to this .rrd file (it takes the file name; with neither --save nor "
              "--serve the recording goes to {} next to the input).")
_SERVE_HELP = "Host Rerun's web viewer on 127.0.0.1, print its URL and serve until Ctrl-C."
_PORT_HELP = "Web-viewer port with --serve (0: any free port)."
_GRPC_HELP = "gRPC port with --serve, which the browser also needs (0: any free port)."


def _show(save: Path | None, serve: bool, port: int, grpc_port: int, blueprint, log, describe) -> None:
    """Run `log(rec)` into the chosen outputs, report, and serve until Ctrl-C if asked."""
    from cfkit.viz.output import ViewerOutput

    with ViewerOutput(save, serve=serve, blueprint=blueprint, web_port=port, grpc_port=grpc_port) as output:
        result = log(output.rec)
        output.finish()
        typer.echo(describe(result))
        if save is not None:
            typer.echo(f"wrote {save} (open it with: rerun {save})")
        if serve:
            with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C is how serving ends, even as the URL is printed
                typer.echo(f"serving the Rerun web viewer at {output.url}")
                typer.echo(f"  (gRPC on 127.0.0.1:{output.server.grpc_port}; press Ctrl-C to stop)")
                output.wait()
            typer.echo("stopped the viewer")


def replay(
    recording: Path = typer.Argument(..., help="A recording (.mcap)."),
    model: Path = typer.Option(None, "--model", help="A run directory: also show the model's prediction, position "
                               "map and LED probability on every frame."),
    save: Path = typer.Option(None, "--save", help=_SAVE_HELP.format("REC.rrd")),
    serve: bool = option(OUTPUT, "serve", "--serve", help=_SERVE_HELP),
    port: int = port_option(OUTPUT, "web_port", "--port", help=_PORT_HELP),
    grpc_port: int = port_option(OUTPUT, "grpc_port", "--grpc-port", help=_GRPC_HELP),
    batch: int = option("cfkit.viz.replay:replay_recording", "batch_frames", "--batch", help="Frames per model "
                        "batch."),
) -> None:
    """Replay a recording in Rerun (with a model's predictions, optionally).

    Replay a recording in Rerun on its own clock: camera image with the true (and predicted) target point and
    heat map, both drones and the camera frustum in 3D, trajectories, LED state and switches, setpoints and
    tracking errors, laid out so the first screen is useful."""
    from cfkit.cli.common import progress
    from cfkit.errors import ConfigError
    from cfkit.learn.run import load_trained
    from cfkit.viz.blueprint import recording_blueprint
    from cfkit.viz.replay import check_replayable, default_output, describe, replay_recording

    if batch < 1:
        raise ConfigError(f"--batch must be at least 1, got {batch}")
    trained = load_trained(model) if model is not None else None
    check_replayable(recording, trained)  # bad input fails here, before any file or server exists
    if save is None and not serve:
        save = default_output(recording)

    def log(rec):
        with progress() as bar:
            task = bar.add_task(f"replaying {recording.name}", total=None, unit="frames")
            return replay_recording(recording, rec, model=trained, batch_frames=batch,
                                    on_progress=lambda done, total: bar.update(task, completed=done, total=total))

    _show(save, serve, port, grpc_port, recording_blueprint(model=trained is not None), log, describe)


@viz_app.command(epilog="Example: cfkit viz dataset data/sim-mini --split T_l --save t_l.rrd")
def dataset(
    directory: Path = typer.Argument(..., help="A dataset directory (written by cfkit split)."),
    split: str = option("cfkit.viz.dataset:log_dataset", "split", "--split", help=f"Only this split: {SPLITS_HELP}."),
    save: Path = typer.Option(None, "--save", help=_SAVE_HELP.format("DIR.rrd")),
    serve: bool = option(OUTPUT, "serve", "--serve", help=_SERVE_HELP),
    port: int = port_option(OUTPUT, "web_port", "--port", help=_PORT_HELP),
    grpc_port: int = port_option(OUTPUT, "grpc_port", "--grpc-port", help=_GRPC_HELP),
) -> None:
    """Show a dataset directory in Rerun.

    Show a dataset: every frame with its label, LED state, exposure and split (browsable by sequence), the
    label-position scatter and histograms."""
    from cfkit.dataset.format import open_dataset
    from cfkit.dataset.splits import split_name
    from cfkit.viz.blueprint import dataset_blueprint
    from cfkit.viz.dataset import default_output, log_dataset

    split = split_name(split) if split is not None else None
    open_dataset(directory)
    if save is None and not serve:
        save = default_output(directory, split)
    _show(save, serve, port, grpc_port, dataset_blueprint(), lambda rec: log_dataset(directory, rec, split),
          lambda stats: f"{stats.path.name}: {stats.frames} frames in {stats.seconds:.1f} s")


@viz_app.command(epilog="Example: cfkit viz run runs/led-p-30 data/sim-mini --count 20")
def run(
    run_dir: Path = typer.Argument(..., help="A run directory (written by cfkit train, ideally also cfkit eval)."),
    dataset_dir: Path = typer.Argument(..., help="The dataset directory the run was evaluated on."),
    count: int = option("cfkit.viz.run:log_run", "count", "--count", help="Worst and best test frames to show "
                        "(each)."),
    save: Path = typer.Option(None, "--save", help=_SAVE_HELP.format("RUN.rrd")),
    serve: bool = option(OUTPUT, "serve", "--serve", help=_SERVE_HELP),
    port: int = port_option(OUTPUT, "web_port", "--port", help=_PORT_HELP),
    grpc_port: int = port_option(OUTPUT, "grpc_port", "--grpc-port", help=_GRPC_HELP),
) -> None:
    """Show a training run in Rerun: worst and best test frames, errors, metrics.

    Show where a model fails and where it works: the worst and best test frames with label, prediction and
    position map, the error distribution, and the metrics per epoch."""
    from cfkit.dataset.format import open_dataset
    from cfkit.errors import ConfigError
    from cfkit.learn.predict import FloatPredictor
    from cfkit.learn.run import PREDICTIONS_FILE, load_trained
    from cfkit.text import number, plural
    from cfkit.viz.blueprint import run_blueprint
    from cfkit.viz.run import default_output, load_predictions, log_run

    if count < 1:
        raise ConfigError(f"--count must be at least 1, got {count}")
    trained = load_trained(run_dir)
    data = open_dataset(dataset_dir)
    FloatPredictor(trained, data.image_size)
    load_predictions(run_dir, data)
    if save is None and not serve:
        save = default_output(run_dir)

    def describe(stats) -> str:
        source = PREDICTIONS_FILE if stats.from_predictions_file else f"the model (no {PREDICTIONS_FILE})"
        return (f"{stats.run.name}: {stats.shown} worst and best of {stats.test_frames} test frames (median error "
                f"{number(stats.median_error_px, '.1f', ' px')}, from {source}), {plural(stats.epochs, 'epoch')} of "
                "metrics")

    _show(save, serve, port, grpc_port, run_blueprint(), lambda rec: log_run(run_dir, dataset_dir, rec, count),
          describe)
