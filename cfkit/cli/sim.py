"""`cfkit sim ...`: the simulated world."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli.common import check_output_file
from cfkit.errors import ConfigError, OutputError

app = typer.Typer(
    help="The simulated world: rooms, drones and the AI-deck camera.",
    epilog="Example: cfkit sim preview --env office --count 16 --out sheet.png --annotate",
    no_args_is_help=True,
    rich_markup_mode="rich",
)

MAX_PREVIEW_FRAMES = 400


@app.command(epilog="Example: cfkit sim envs")
def envs(describe: bool = typer.Option(False, "--describe", help="Add a one-line description of each room.")) -> None:
    """Print the names of the simulated environments, one per line."""
    from cfkit.sim.environments import environment_description, environment_names

    for name in environment_names():
        typer.echo(f"{name}\t{environment_description(name)}" if describe else name)


@app.command(epilog="Example: cfkit sim preview --env mocap-lab --seed 3 --count 16 --out sheet.png --annotate")
def preview(
    env: str = typer.Option("mocap-lab", "--env", help="Environment name (see `cfkit sim envs`)."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same sheet."),
    count: int = typer.Option(16, "--count", help=f"Number of frames, 1 to {MAX_PREVIEW_FRAMES}."),
    out: Path = typer.Option(..., "--out", help="PNG or JPEG file to write."),
    annotate: bool = typer.Option(False, "--annotate", help="Mark the true target point; print LED state, "
                                  "distance and exposure under each frame."),
) -> None:
    """Write a contact sheet of random simulated camera frames."""
    import cv2

    from cfkit.sim.environments import environment_names
    from cfkit.sim.preview import contact_sheet, render_previews

    if env not in environment_names():
        raise ConfigError(f"unknown environment {env!r}; choose from {', '.join(environment_names())}")
    if not 1 <= count <= MAX_PREVIEW_FRAMES:
        raise ConfigError(f"--count must be between 1 and {MAX_PREVIEW_FRAMES}, got {count}")
    check_output_file(out, (".png", ".jpg", ".jpeg"))
    frames, notes = render_previews(env, seed, count)
    sheet = contact_sheet(frames, notes if annotate else None)
    if not cv2.imwrite(str(out), sheet):
        raise OutputError(out, "OpenCV could not write the image")
    typer.echo(f"wrote {out} ({count} frames of {env}, seed {seed})")


@app.command(epilog="Example: cfkit sim generate --out recordings --sequences 6 --duration 30 --fps 15 --seed 1")
def generate(
    out: Path = typer.Option(..., "--out", help="Output directory: one seq-NNNN.mcap per sequence."),
    sequences: int = typer.Option(4, "--sequences", help="Number of sequences."),
    duration: float = typer.Option(30.0, "--duration", help="Length of each sequence, s."),
    fps: float = typer.Option(10.0, "--fps", help="Camera frame rate, Hz."),
    seed: int = typer.Option(0, "--seed", help="Seed: the same seed gives the same files."),
    env: list[str] = typer.Option(None, "--env", help="Rooms to rotate over (repeat the option); default: all."),
    led_mode: str = typer.Option("toggle", "--led-mode", help="LED schedule: toggle, on, off or independent."),
    workers: int = typer.Option(1, "--workers", help="Sequences generated in parallel processes."),
    force: bool = typer.Option(False, "--force", help="Replace the contents of an existing --out directory."),
) -> None:
    """Simulate recording sequences in virtual time (as fast as it renders) and write them as MCAP, with the
    simulator's ground truth and a coverage report (table and PNG) per sequence."""
    from rich.console import Console
    from rich.table import Table

    from cfkit.cli.common import prepare_output_dir, progress
    from cfkit.sim.environments import environment_names
    from cfkit.sim.generate import GenerateConfig
    from cfkit.sim.generate import generate as run_generate

    config = GenerateConfig(out=out, sequences=sequences, duration_s=duration, fps=fps, seed=seed,
                            environments=tuple(env) if env else tuple(environment_names()), led_mode=led_mode,
                            workers=workers)
    prepare_output_dir(out, force)
    with progress() as bar:
        task = bar.add_task(f"generating {sequences} sequences", total=None)
        reports = run_generate(config, lambda done, total: bar.update(task, completed=done, total=total))
    table = Table("sequence", "room", "exposure", "frames", "in view", "image cells", "distance [m]", "LED on/off")
    for report in reports:
        c = report.coverage
        distance = f"{c['distance_m'][0]:.2f}-{c['distance_m'][1]:.2f}" if c["distance_m"] else "-"
        table.add_row(report.path.name, report.environment, report.exposure, str(report.frames), str(c["visible"]),
                      f"{c['cells_covered']:.0%}", distance, f"{c['led']['on']}/{c['led']['off']}")
    Console().print(table)
    typer.echo(f"wrote {len(reports)} recordings and coverage PNGs to {out}")
