"""`cfkit demo`: the whole pipeline on the simulator, in one command."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli.common import prepare_output_dir
from cfkit.errors import ConfigError


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit demo --out demo")(demo)


def demo(
    out: Path = typer.Option(Path("demo"), "--out", help="Directory for everything the demo makes."),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
    force: bool = typer.Option(False, "--force", help="Replace the contents of an existing --out directory."),
    flight: float = typer.Option(10.0, "--flight", help="Length of the recording flight's plan, s (0: no flight)."),
) -> None:
    """Run cfkit end to end on the simulator and write every result under --out.

    In order: a contact sheet of simulated AI-deck frames per room (preview-*.png); three short simulated
    recordings with their coverage reports (recordings/); a recording flight with `cfkit record` against
    `cfkit sim serve` running in the background (flight.mcap); the dataset split (data/); a short training of
    BAS, LED-P and DUMMY and their evaluation (runs/); the int8 export of the BAS model (deploy/); the flight
    replayed in Rerun with that model's predictions (flight.rrd, when the viz extra is installed).
    """
    import cv2

    from cfkit.cli.common import progress
    from cfkit.sim.environments import environment_names
    from cfkit.sim.generate import GenerateConfig, generate
    from cfkit.sim.preview import contact_sheet, render_previews

    out = prepare_output_dir(out, force)
    for name in environment_names():
        frames, notes = render_previews(name, seed, 16)
        path = out / f"preview-{name}.png"
        cv2.imwrite(str(path), contact_sheet(frames, notes))
        typer.echo(f"wrote {path}")
    config = GenerateConfig(out=out / "recordings", sequences=3, duration_s=12.0, fps=10.0, seed=seed,
                            distance_range_m=(0.25, 1.1), led_interval_s=(0.5, 2.0), workers=2)
    with progress() as bar:
        task = bar.add_task("recording 3 simulated sequences", total=None)
        reports = generate(config, lambda done, total: bar.update(task, completed=done, total=total))
    for report in reports:
        typer.echo(f"wrote {report.path} ({report.frames} frames, {report.environment}, exposure {report.exposure}; "
                   f"target in view in {report.coverage['visible']}) and {report.coverage_png.name}")
    if flight < 0:
        raise ConfigError(f"--flight must be 0 (no flight) or a duration in seconds, got {flight}")
    if flight > 0:
        fly(out / "flight.mcap", seed, flight)
    learn(out, seed)


def learn(out: Path, seed: int) -> None:
    """Split everything recorded, train and evaluate three strategies briefly, export, replay."""
    from cfkit.cli import export as export_cli
    from cfkit.cli.learn import evaluate, train
    from cfkit.dataset.build import build_dataset
    from cfkit.dataset.format import open_dataset, summary_lines
    from cfkit.dataset.recipe import SplitConfig

    inputs = [out / "recordings"] + ([out / "flight.mcap"] if (out / "flight.mcap").exists() else [])
    data = out / "data"
    build_dataset(inputs, SplitConfig(name="demo", labeled=60, size=160, test_fraction=0.34, seed=seed), data)
    for line in summary_lines(open_dataset(data)):
        typer.echo(line)
    runs = out / "runs"
    # Demo-sized: a few minutes in all. The paper's comparison is benchmarks/paper_table.py.
    for strategy, epochs in (("dummy", 1), ("bas", 60), ("ledp", 8)):
        train(dataset=data, strategy=strategy, lam=None, labeled=None, labeled_fraction=None, epochs=epochs, batch=64,
              seed=seed, device="cpu", precision="bf16", variant="reference", out=runs / strategy, resume=False,
              dry_run=False)
        evaluate(run=runs / strategy, dataset=data, split="test", decode="argmax")
    export_cli.export(run=runs / "bas", out=out / "deploy", calib=data, qat_epochs=0, calib_frames=64, band_rows=1,
                      seed=seed, force=False)
    replay_flight(out, runs / "bas")


def replay_flight(out: Path, model: Path) -> None:
    """The flight in Rerun with the model's predictions, if rerun-sdk is installed (the viz extra)."""
    import importlib.util

    if not (out / "flight.mcap").exists():
        return
    if importlib.util.find_spec("rerun") is None:
        typer.echo("skipped the Rerun replay: install the viz extra (pip install 'cfkit[viz]')")
        return
    from cfkit.cli.viz import replay

    replay(recording=out / "flight.mcap", model=model, save=out / "flight.rrd", serve=False, port=9090,
           grpc_port=9876, batch=32)


def fly(path: Path, seed: int, duration_s: float = 10.0) -> None:
    """`cfkit record` against `cfkit sim serve` (in this process, on free ports, over UDP, TCP and sim://)."""
    from cfkit.cli.record import live_status, quiet_cflib, report
    from cfkit.record.config import RecordConfig
    from cfkit.record.record import record
    from cfkit.sim.serve import ServeConfig, serve

    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, env="office", seed=seed, fps=15.0,
                           inprocess=False)) as sim:
        typer.echo(f"flying against the simulator: {sim.record_command(str(path))} --duration {duration_s:g}")
        config = RecordConfig(target=sim.crazyflies["target"], observer=sim.crazyflies["observer"],
                              camera=sim.camera, mocap=sim.mocap, out=path, duration_s=duration_s, seed=seed)
        with quiet_cflib(), live_status() as on_status:
            result = record(config, on_status=on_status)
    report(result)
