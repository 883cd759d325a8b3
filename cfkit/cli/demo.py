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

    Today: a contact sheet of simulated AI-deck frames per room (preview-*.png), two short simulated
    recordings with their coverage reports (recordings/), then a 10 s recording flight with `cfkit record`
    against `cfkit sim serve` running in the background (flight.mcap).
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
    config = GenerateConfig(out=out / "recordings", sequences=2, duration_s=10.0, fps=10.0, seed=seed)
    with progress() as bar:
        task = bar.add_task("recording 2 simulated sequences", total=None)
        reports = generate(config, lambda done, total: bar.update(task, completed=done, total=total))
    for report in reports:
        typer.echo(f"wrote {report.path} ({report.frames} frames, {report.environment}, exposure {report.exposure}; "
                   f"target in view in {report.coverage['visible']}) and {report.coverage_png.name}")
    if flight < 0:
        raise ConfigError(f"--flight must be 0 (no flight) or a duration in seconds, got {flight}")
    if flight > 0:
        fly(out / "flight.mcap", seed, flight)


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
