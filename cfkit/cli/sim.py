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
