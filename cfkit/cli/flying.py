"""What the flying commands share on the command line: `cfkit record`, `cfkit fly-track` and the demo's flights.

The `--rerun` viewer, cflib kept quiet, the live figures on stderr (`recording_table`, `tracking_table`) and the
closing lines (`print_recording`, `print_tracking`), which end an early stop with the error that sets the exit
code (`raise_unless_completed`).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator

import typer

from cfkit.errors import FlightAborted, Interrupted
from cfkit.text import number


@contextlib.contextmanager
def live_viewer(target: str | None) -> Iterator[object]:
    """A `cfkit.viz.live.LiveViewer` for `--rerun TARGET` (None without it), closed when the block ends."""
    if not target:
        yield None
        return
    from cfkit.viz.live import LiveViewer, ViewerTarget

    where = ViewerTarget.parse(target)
    viewer = LiveViewer.open(save=where.save, serve=where.serve, connect=where.connect)
    if viewer.url:
        typer.echo(f"watch live at {viewer.url}", err=True)
    try:
        yield viewer
    finally:
        viewer.close()
        if where.save is not None:
            typer.echo(f"wrote {target} (open it with: rerun {target})")


@contextlib.contextmanager
def quiet_cflib() -> Iterator[None]:
    """cflib logs every connection step at INFO: keep it to warnings unless cfkit runs with --verbose."""
    logger = logging.getLogger("cflib")
    previous = logger.level
    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(previous)


def recording_table(status, command: str = "cfkit record"):
    """The live figures: a title line (`command`, the phase), a table of both drones, the camera and coverage."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    plan = (f"plan {status.plan_time_s:5.1f} / {status.duration_s:g} s" if status.plan_time_s is not None
            else f"{status.elapsed_s:5.1f} s")
    table = Table(box=None, pad_edge=False, header_style="bold")
    for column in ("drone", "battery", "link", "latency", "tracked", "mocap"):
        table.add_column(column)
    for role, drone in status.drones.items():
        link = number(drone.link_quality, ".0f", " %") if drone.connected else "[red]lost[/red]"
        tracked = "yes" if drone.tracked else "[red]no[/red]"
        table.add_row(role, number(drone.battery_v, ".2f", " V"), link, number(drone.latency_ms, ".0f", " ms"),
                      tracked, number(status.mocap_hz.get(role), ".0f", " Hz"))
    led = f"0x{status.led_bitmask:02X}" if status.led_bitmask is not None else "-"
    lines = [
        Text.from_markup(f"[bold]{command}[/bold]: {status.phase}, {plan}"),
        table,
        Text(f"camera {status.fps:4.1f} fps, {status.frames} frames, {status.dropped_frames} dropped; LED {led}"),
        Text(f"coverage: target in view in {status.visible_frames} frames, {status.coverage_cells:.0%} of the "
             "image cells"),
    ]
    if status.reason:
        lines.append(Text(f"ending: {status.reason}"))
    return Group(*lines)


def tracking_table(status):
    """The live figures of `cfkit record`, plus the servo's state, the tracking error and the latency."""
    from rich.console import Group
    from rich.text import Text

    base = recording_table(status, "cfkit fly-track")
    error = f"error {number(status.error_m * 100, '.1f', ' cm')} (mean {number(status.mean_error_m * 100, '.1f')})"
    line = (f"{status.mode} servo {status.servo_mode or '-'}; {error}; {status.confident}/{status.predictions} "
            f"detections confident")
    if status.mode == "ground":
        line += f"; latency {number(status.latency_ms, '.1f', ' ms')}"
    return Group(base, Text(line))


@contextlib.contextmanager
def live_status(render: Callable = recording_table) -> Iterator[Callable]:
    """An `on_status` callback that shows the figures (`render(status)`, a rich renderable) with `rich.live` on
    stderr (4 refreshes a second)."""
    from rich.console import Console
    from rich.live import Live

    console = Console(stderr=True)
    with Live(console=console, refresh_per_second=4, transient=False, auto_refresh=True) as live:
        def on_status(status) -> None:
            live.update(render(status))

        yield on_status
    if not console.is_terminal:
        console.line()  # off a terminal the last figures end without a newline


def print_recording(result) -> None:
    """Print how a recording flight went; raise the error that gives the exit code of an early end."""
    if result.path is not None:
        c = result.coverage or {}
        typer.echo(f"wrote {result.path}: {result.frames} frames ({result.dropped_frames} dropped), "
                   f"{result.scripted_s:.1f} s of the plan, target in view in {c.get('visible', 0)}, "
                   f"image cells {c.get('cells_covered', 0.0):.0%}"
                   + (f"; coverage in {result.coverage_png.name}" if result.coverage_png else ""))
    raise_unless_completed(result)


def print_tracking(result) -> None:
    """Print how a tracking flight went; raise the error that gives the exit code of an early end."""
    if result.path is not None:
        mean = number(result.error_mean_m * 100, ".1f", " cm")
        std = number(result.error_std_m * 100, ".1f", " cm")
        line = (f"wrote {result.path}: {result.frames} frames ({result.dropped_frames} dropped), "
                f"{result.tracked_s:.1f} s tracked, position error on the plane mean {mean}, std {std}")
        if result.latencies_ms:
            line += (f"; latency capture -> setpoint median {result.latency_ms(50):.1f} ms, p95 "
                     f"{result.latency_ms(95):.1f} ms ({len(result.latencies_ms)} frames)")
        typer.echo(line)
    raise_unless_completed(result)


def raise_unless_completed(result) -> None:
    """A flight that ended early becomes the error that says why, what landed and whether the file is valid
    (exit code 130 for Ctrl-C, 1 for a safety landing)."""
    if result.completed:
        return
    landed = [role for role, ok in result.landed.items() if ok]
    outcome = f"landed: {', '.join(landed) or 'none'}; the file is {'valid' if result.clean else 'cut off'}"
    if result.reason in ("interrupted", "emergency stop"):
        raise Interrupted(f"{result.reason}: {result.detail}; {outcome}")
    raise FlightAborted(result.reason, result.detail, outcome)
