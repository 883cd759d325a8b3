"""`cfkit fly-track` (the closed-loop tracking experiment) and `cfkit track-report` (its figures)."""

from __future__ import annotations

import math
from datetime import datetime
from pathlib import Path

import typer

FLY_EXAMPLE = ("Example: cfkit fly-track --target udp://127.0.0.1:19851 --observer udp://127.0.0.1:19850 "
               "--camera tcp://127.0.0.1:5000 --mocap sim://127.0.0.1:19900 --model runs/train/led-p-30 "
               "--trajectory sweep --duration 30 --out led-p-30.mcap  (against `cfkit sim serve`)")
REPORT_EXAMPLE = "Example: cfkit track-report led-p-30.mcap bas-30.mcap --plot tracking.png"


def register(app: typer.Typer) -> None:
    app.command("fly-track", epilog=FLY_EXAMPLE)(fly_track_command)
    app.command("track-report", epilog=REPORT_EXAMPLE)(track_report_command)


def fly_track_command(
    target: str = typer.Option(..., "--target", help="Target drone's cflib URI (radio://..., udp://..., simlink://...)."),
    observer: str = typer.Option(..., "--observer", help="Observer drone's cflib URI (the one with the AI-deck)."),
    camera: str = typer.Option("", "--camera", help="AI-deck stream tcp://HOST[:PORT] (required in ground mode; "
                               "onboard, recorded when given)."),
    mocap: str = typer.Option(..., "--mocap", help="Motion capture: vicon://HOST, optitrack://HOST, "
                              "qualisys://HOST[:PORT], vrpn://HOST[:PORT], sim://HOST:PORT."),
    model: Path = typer.Option(None, "--model", help="Run directory of the network (cfkit train); required in "
                               "ground mode."),
    trajectory: str = typer.Option("sweep", "--trajectory", help="Target trajectory: sweep, figure8 or steps."),
    duration: float = typer.Option(30.0, "--duration", help="Length of the trajectory, s."),
    mode: str = typer.Option("ground", "--mode", help="ground: network and controller on this host; onboard: the "
                             "observer's own GAP8 and STM32 apps, started and watched over CRTP."),
    out: Path = typer.Option(None, "--out", help="MCAP file to write (never overwritten); default "
                             "runs/fly-track/<time>.mcap."),
    rerun: str = typer.Option(None, "--rerun", help="Watch live in Rerun: 'serve', a FILE.rrd, or a running "
                              "viewer's rerun+http://HOST:PORT/proxy URL."),
    int8: bool = typer.Option(False, "--int8", help="Ground mode: run the integer network (the GAP8's arithmetic)."),
    blob: Path = typer.Option(None, "--blob", help="The integer network for --int8: model_int8.bin or a cfkit "
                              "export directory (default: RUN/model_int8.bin)."),
    distance: float = typer.Option(0.8, "--distance", help="Camera-to-target distance at the start, m."),
    height: float = typer.Option(1.0, "--height", help="Observer's height at the start, m."),
    amplitude_y: float = typer.Option(0.3, "--amplitude-y", help="Lateral amplitude of the trajectory, m (shrunk "
                                      "to fit the geofence)."),
    amplitude_z: float = typer.Option(0.2, "--amplitude-z", help="Vertical amplitude, m (shrunk to fit)."),
    period: float = typer.Option(16.0, "--period", help="Period of the sweep and the figure eight, s."),
    time_constant: float = typer.Option(0.5, "--time-constant", help="The servo's time constant at the start "
                                        "distance, s (sets its gains)."),
    min_confidence: float = typer.Option(
        0.2, "--min-confidence", help="Detections below this count as not seen (the position map's peak; a perfect "
        "network gives 0.2-0.8, by where the target falls in its 8-px cell)."),
    land_after: float = typer.Option(5.0, "--land-after", help="Land when the target stays unseen this long, s."),
    led_mode: str = typer.Option("on", "--led-mode", help="Target LEDs: on, off, toggle or independent."),
    seed: int = typer.Option(0, "--seed", help="Seed of the LED schedule."),
    bodies: str = typer.Option("target=target,observer=observer", "--bodies",
                               help="Rigid-body names in the motion capture: target=NAME,observer=NAME."),
    geofence: str = typer.Option(None, "--geofence", help="Flight volume xmin,ymin,zmin,xmax,ymax,zmax (m, world); "
                                 "required unless --mocap is the simulator's sim://."),
    calibration: Path = typer.Option(None, "--calibration", help="Camera calibration (YAML/JSON)."),
    simulated: bool = typer.Option(None, "--simulated/--real", help="Mark the recording simulated or real."),
    environment: str = typer.Option("", "--environment", help="Name of the room or lab, for the metadata."),
    connect_timeout: float = typer.Option(10.0, "--connect-timeout", help="Deadline of each link's connect, s."),
) -> None:
    """Fly the tracking experiment (paper section V-E): the target flies a scripted trajectory, the observer keeps it
    centred by visual servoing on the network's detections, moving on the vertical plane orthogonal to its camera
    axis at constant yaw. Both land at the end, on Ctrl-C, on link loss, low battery, lost tracking, a geofence
    breach, or when the target stays lost; the observer hovers after 750 ms without a detection. Everything is
    recorded to MCAP, plus the predictions, the controller's state and the tracking error."""
    from cfkit.cli.record import live_status, live_viewer, quiet_cflib
    from cfkit.flight.config import parse_bodies, parse_geofence
    from cfkit.track.config import TrackConfig
    from cfkit.track.fly_track import fly_track

    if out is None:
        out = Path("runs") / "fly-track" / f"{datetime.now():%Y%m%d-%H%M%S}.mcap"
        out.parent.mkdir(parents=True, exist_ok=True)
    config = TrackConfig(
        target=target, observer=observer, camera=camera, mocap=mocap, out=out, model=model, mode=mode, int8=int8,
        blob=blob, trajectory=trajectory, duration_s=duration, distance_m=distance, height_m=height,
        amplitude_y_m=amplitude_y, amplitude_z_m=amplitude_z, period_s=period, time_constant_s=time_constant,
        min_confidence=min_confidence, land_after_s=land_after, led_mode=led_mode, seed=seed,
        bodies=parse_bodies(bodies), geofence=parse_geofence(geofence) if geofence else None, simulated=simulated,
        calibration=calibration, environment=environment, connect_timeout_s=connect_timeout,
    )
    with live_viewer(rerun) as viewer, quiet_cflib(), live_status(status_table) as on_status:
        result = fly_track(config, listener=viewer, on_status=on_status)
    report(result)


def _number(value: float, fmt: str, unit: str = "") -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:{fmt}}{unit}"


def status_table(status):
    """The live figures of `cfkit record`, plus the servo's state, the tracking error and the latency."""
    from rich.console import Group
    from rich.text import Text

    from cfkit.cli.record import status_table as record_table

    base = record_table(status, "cfkit fly-track")
    error = f"error {_number(status.error_m * 100, '.1f', ' cm')} (mean {_number(status.mean_error_m * 100, '.1f')})"
    line = (f"{status.mode} servo {status.servo_mode or '-'}; {error}; {status.confident}/{status.predictions} "
            f"detections confident")
    if status.mode == "ground":
        line += f"; latency {_number(status.latency_ms, '.1f', ' ms')}"
    return Group(base, Text(line))


def report(result) -> None:
    """Print how the flight went; raise the error that gives the exit code of an early end."""
    from cfkit.cli.record import raise_unless_completed

    if result.path is not None:
        mean = _number(result.error_mean_m * 100, ".1f", " cm")
        std = _number(result.error_std_m * 100, ".1f", " cm")
        line = (f"wrote {result.path}: {result.frames} frames ({result.dropped_frames} dropped), "
                f"{result.tracked_s:.1f} s tracked, position error on the plane mean {mean}, std {std}")
        if result.latencies_ms:
            line += (f"; latency capture -> setpoint median {result.latency_ms(50):.1f} ms, p95 "
                     f"{result.latency_ms(95):.1f} ms ({len(result.latencies_ms)} frames)")
        typer.echo(line)
    raise_unless_completed(result)


def track_report_command(
    files: list[Path] = typer.Argument(..., help="fly-track recordings (MCAP)."),
    plot: Path = typer.Option(None, "--plot", help="Figure to write (PNG); default <first file>.track.png."),
    json_out: Path = typer.Option(None, "--json", help="Also write the figures as JSON."),
) -> None:
    """Print the mean and standard deviation of the observer's position error on its plane against the ideal
    trajectory, and the loop latency, of each run; write a plot of measured vs ideal y and z over time (as the
    paper's Fig. 7) and, given several runs, a comparison table."""
    from cfkit.track.report import track_report

    result = track_report(list(files), plot, json_out)
    for line in result.lines:
        typer.echo(line)
    if result.table:
        typer.echo("")
        typer.echo(result.table)
    typer.echo(f"wrote {result.plot}" + (f" and {result.json}" if result.json else ""))
