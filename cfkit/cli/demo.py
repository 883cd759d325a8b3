"""`cfkit demo`: the whole pipeline on the simulator, in one command."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli.common import prepare_output_dir


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit demo --out demo")(demo)


def demo(
    out: Path = typer.Option(Path("demo"), "--out", help="Directory for everything the demo makes."),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
    force: bool = typer.Option(False, "--force", help="Replace the contents of an existing --out directory."),
) -> None:
    """Run cfkit end to end on the simulator and write every result under --out.

    Today: a contact sheet of simulated AI-deck frames per room (preview-*.png), then two short simulated
    recordings with their coverage reports (recordings/).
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
