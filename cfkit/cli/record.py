"""`cfkit record`: fly the scripted recording flight with two Crazyflies and record it (live figures on stderr)."""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable, Iterator
from pathlib import Path

import typer

from cfkit.errors import FlightAborted, Interrupted

EXAMPLE = ("Example: cfkit record --target radio://0/80/2M/E7E7E7E702 --observer radio://0/80/2M/E7E7E7E701 "
           "--camera tcp://192.168.4.1:5000 --mocap vicon://10.0.0.2 --bodies target=cf2,observer=cf1 "
           "--geofence -1.5,-1.5,0.3,1.5,1.5,1.8 --out seq-0001.mcap --duration 120 --seed 1")


def register(app: typer.Typer) -> None:
    app.command("record", epilog=EXAMPLE)(record_command)


def record_command(
    target: str = typer.Option(..., "--target", help="Target drone's cflib URI (radio://..., udp://..., simlink://...)."),
    observer: str = typer.Option(..., "--observer", help="Observer drone's cflib URI (the one with the AI-deck)."),
    camera: str = typer.Option(..., "--camera", help="AI-deck stream: tcp://HOST[:PORT]."),
    mocap: str = typer.Option(..., "--mocap", help="Motion capture: vicon://HOST, optitrack://HOST, "
                              "qualisys://HOST[:PORT], vrpn://HOST[:PORT], mock, sim://HOST:PORT."),
    out: Path = typer.Option(..., "--out", help="MCAP file to write (never overwritten)."),
    duration: float = typer.Option(60.0, "--duration", help="Length of the scripted flight, s."),
    led_mode: str = typer.Option("toggle", "--led-mode", help="LED schedule: toggle, on, off or independent."),
    exposure: str = typer.Option(None, "--exposure", help="Exposure: dark, normal or bright (0-2). Set on a "
                                 "simulated observer; recorded as given on a stock AI-deck (it has no such setting)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the flight plan and LED schedule."),
    bodies: str = typer.Option("target=target,observer=observer", "--bodies",
                               help="Rigid-body names in the motion capture: target=NAME,observer=NAME."),
    geofence: str = typer.Option(None, "--geofence", help="Flight volume xmin,ymin,zmin,xmax,ymax,zmax (m, world); "
                                 "required unless --mocap is the simulator's sim://, which says where its room is."),
    calibration: Path = typer.Option(None, "--calibration", help="Camera calibration (YAML/JSON); default: the "
                                     "nominal AI-deck one."),
    simulated: bool = typer.Option(None, "--simulated/--real", help="Mark the recording simulated or real "
                                   "(default: simulated when --mocap is sim:// or a drone is simlink://)."),
    environment: str = typer.Option("", "--environment", help="Name of the room or lab, for the metadata."),
    connect_timeout: float = typer.Option(10.0, "--connect-timeout", help="Deadline of each link's connect, s."),
    rerun: str = typer.Option(None, "--rerun", help="Watch live in Rerun: 'serve' (web viewer on 127.0.0.1), a "
                              "FILE.rrd to write, or a running viewer's rerun+http://HOST:PORT/proxy URL."),
) -> None:
    """Fly and record one data-collection sequence with two Crazyflies.

    Check every link, take off both drones, fly the scripted target trajectory and observer motion with the LED
    schedule, record everything to one MCAP file and land both at the end, on Ctrl-C, on link loss, low battery,
    lost tracking or a geofence breach. A second Ctrl-C stops the motors at once. The file is valid whatever
    happens."""
    from cfkit.flight.config import parse_bodies, parse_geofence
    from cfkit.record.config import RecordConfig
    from cfkit.record.record import record

    config = RecordConfig(
        target=target, observer=observer, camera=camera, mocap=mocap, out=out, duration_s=duration,
        led_mode=led_mode, exposure=exposure, seed=seed, bodies=parse_bodies(bodies),
        geofence=parse_geofence(geofence) if geofence else None, simulated=simulated, calibration=calibration,
        environment=environment, connect_timeout_s=connect_timeout,
    )
    with live_viewer(rerun) as viewer, quiet_cflib(), live_status() as on_status:
        result = record(config, listener=viewer, on_status=on_status)
    report(result)


@contextlib.contextmanager
def live_viewer(target: str | None) -> Iterator[object]:
    """A `cfkit.viz.live.LiveViewer` for `--rerun` (None without it), closed when the block ends."""
    if not target:
        yield None
        return
    from cfkit.errors import ConfigError
    from cfkit.viz.live import LiveViewer

    if target == "serve":
        viewer = LiveViewer.open(serve=True)
    elif target.startswith("rerun+http://"):
        viewer = LiveViewer.open(connect=target)
    elif target.endswith(".rrd"):
        viewer = LiveViewer.open(save=Path(target))
    else:
        raise ConfigError(f"--rerun {target!r}: expected serve, a FILE.rrd or a rerun+http://HOST:PORT/proxy URL")
    if viewer.url:
        typer.echo(f"watch live at {viewer.url}", err=True)
    try:
        yield viewer
    finally:
        viewer.close()
        if target.endswith(".rrd"):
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


def _number(value: float, fmt: str, unit: str = "") -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:{fmt}}{unit}"


def status_table(status, command: str = "cfkit record"):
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
        link = _number(drone.link_quality, ".0f", " %") if drone.connected else "[red]lost[/red]"
        tracked = "yes" if drone.tracked else "[red]no[/red]"
        table.add_row(role, _number(drone.battery_v, ".2f", " V"), link, _number(drone.latency_ms, ".0f", " ms"),
                      tracked, _number(status.mocap_hz.get(role), ".0f", " Hz"))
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


@contextlib.contextmanager
def live_status(render: Callable = status_table) -> Iterator[Callable]:
    """An `on_status` callback that shows the figures (`render(status)`, a rich renderable) with `rich.live` on
    stderr (4 refreshes a second)."""
    from rich.console import Console
    from rich.live import Live

    console = Console(stderr=True)
    latest = {}
    with Live(console=console, refresh_per_second=4, transient=False, auto_refresh=True) as live:
        def on_status(status) -> None:
            latest["status"] = status
            live.update(render(status))

        yield on_status
    if not console.is_terminal:
        console.line()  # off a terminal the last figures end without a newline


def report(result) -> None:
    """Print how the flight went; raise the error that gives the exit code of an early end."""
    if result.path is not None:
        c = result.coverage or {}
        typer.echo(f"wrote {result.path}: {result.frames} frames ({result.dropped_frames} dropped), "
                   f"{result.scripted_s:.1f} s of the plan, target in view in {c.get('visible', 0)}, "
                   f"image cells {c.get('cells_covered', 0.0):.0%}"
                   + (f"; coverage in {result.coverage_png.name}" if result.coverage_png else ""))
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
