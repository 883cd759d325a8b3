"""`cfkit fly-track` (the closed-loop tracking experiment) and `cfkit track-report` (its figures)."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli import completion
from cfkit.cli.config import config_option, effective_metadata
from cfkit.cli.defaults import option

TRACK = "cfkit.track.config:TrackConfig"
REPORT = "cfkit.track.report:track_report"
FLY_EXAMPLE = ("Example: cfkit fly-track --target udp://127.0.0.1:19851 --observer udp://127.0.0.1:19850 "
               "--camera tcp://127.0.0.1:5000 --mocap sim://127.0.0.1:19900 --model runs/led-p-30 "
               "--trajectory sweep --duration 30 --out led-p-30.mcap  (against `cfkit sim serve`)")
REPORT_EXAMPLE = "Example: cfkit track-report led-p-30.mcap bas-30.mcap --plot tracking.png"


def register(app: typer.Typer) -> None:
    app.command("fly-track", epilog=FLY_EXAMPLE)(fly_track_command)
    app.command("track-report", epilog=REPORT_EXAMPLE)(track_report_command)


def fly_track_command(
    config_file: Path = config_option(),  # read by its callback, before the other options
    target: str = typer.Option(..., "--target", autocompletion=completion.drone_uris,
                               help="Target drone's cflib URI (radio://..., udp://..., serial://..., simlink://...)."),
    observer: str = typer.Option(..., "--observer", autocompletion=completion.drone_uris,
                                 help="Observer drone's cflib URI (the one with the AI-deck)."),
    camera: str = typer.Option("", "--camera", autocompletion=completion.camera_uris,
                               help="AI-deck stream tcp://HOST[:PORT] (required in ground mode; "
                               "onboard, recorded when given)."),
    mocap: str = typer.Option(..., "--mocap", autocompletion=completion.mocap_uris,
                              help="Motion capture: vicon://HOST, optitrack://HOST, "
                              "qualisys://HOST[:PORT], vrpn://HOST[:PORT], sim://HOST:PORT."),
    model: Path = option(TRACK, "model", "--model", help="Run directory of the network (cfkit train); required in "
                         "ground mode."),
    trajectory: str = option(TRACK, "trajectory", "--trajectory", help="Target trajectory: sweep, figure8 or "
                             "steps."),
    duration: float = option(TRACK, "duration_s", "--duration", help="Length of the trajectory, s."),
    mode: str = option(TRACK, "mode", "--mode", help="ground: network and controller on this host; onboard: the "
                       "observer's own GAP8 and STM32 apps, started and watched over CRTP."),
    out: Path = typer.Option(None, "--out", help="MCAP file to write (never overwritten); default "
                             "runs/fly-track/<time>.mcap."),
    rerun: str = typer.Option(None, "--rerun", help="Watch live in Rerun: 'serve', a FILE.rrd, or a running "
                              "viewer's rerun+http://HOST:PORT/proxy URL."),
    int8: bool = option(TRACK, "int8", "--int8", help="Ground mode: run the integer network (the GAP8's "
                        "arithmetic)."),
    blob: Path = option(TRACK, "blob", "--blob", help="The integer network for --int8: model_int8.bin or a cfkit "
                        "export directory (default: RUN/model_int8.bin)."),
    distance: float = option(TRACK, "distance_m", "--distance", help="Camera-to-target distance at the start, m."),
    height: float = option(TRACK, "height_m", "--height", help="Observer's height at the start, m."),
    amplitude_y: float = option(TRACK, "amplitude_y_m", "--amplitude-y", help="Lateral amplitude of the "
                                "trajectory, m (shrunk to fit the geofence)."),
    amplitude_z: float = option(TRACK, "amplitude_z_m", "--amplitude-z", help="Vertical amplitude, m (shrunk to "
                                "fit)."),
    period: float = option(TRACK, "period_s", "--period", help="Period of the sweep and the figure eight, s."),
    time_constant: float = option(TRACK, "time_constant_s", "--time-constant", help="The servo's time constant at "
                                  "the start distance, s (sets its gains)."),
    min_confidence: float = option(
        TRACK, "min_confidence", "--min-confidence", help="Detections below this count as not seen (the position "
        "map's peak; a perfect network gives 0.2-0.8, by where the target falls in its 8-px cell)."),
    tracker: str = option(TRACK, "tracker", "--tracker", help="What the servo steers on: kalman (a gated "
                          "constant-velocity filter on the detections; a confident jump beyond its gate holds the "
                          "observer; in ground mode it follows the peak that continues its track, not a higher one "
                          "elsewhere) or none (the newest confident detection)."),
    track_accel: float = option(TRACK, "track_accel_psd", "--track-accel", help="With --tracker kalman: the "
                                "filter's process noise, px^2/s^3 (the image point's acceleration it allows; "
                                "larger gates looser and lags less)."),
    land_after: float = option(TRACK, "land_after_s", "--land-after", help="Land when the target stays unseen this "
                               "long, s."),
    led_mode: str = option(TRACK, "led_mode", "--led-mode", help="Target LEDs: on, off, toggle or independent."),
    seed: int = option(TRACK, "seed", "--seed", help="Seed of the LED schedule."),
    bodies: str = typer.Option("target=target,observer=observer", "--bodies", show_default=False,
                               help="Rigid-body names in the motion capture, as target=NAME,observer=NAME "
                               "(default: the bodies named target and observer)."),
    geofence: str = option(TRACK, "geofence", "--geofence", help="Flight volume, six "
                           "comma-separated numbers: xmin, ymin, zmin, xmax, ymax, zmax (m, world); required "
                           "unless --mocap is the simulator's sim://."),
    calibration: Path = option(TRACK, "calibration", "--calibration", help="Camera calibration (YAML/JSON)."),
    simulated: bool = option(TRACK, "simulated", "--simulated/--real", help="Mark the recording simulated or "
                             "real."),
    environment: str = option(TRACK, "environment", "--environment", help="Name of the room or lab, for the "
                              "metadata."),
    connect_timeout: float = option(TRACK, "connect_timeout_s", "--connect-timeout", help="Deadline of each "
                                    "link's connect, s."),
    gap8_console: str = option(TRACK, "gap8_console", "--gap8-console", help="Onboard mode: serial port on the "
                               "GAP8's UART (/dev/ttyUSB0, or cfkit sim serve --gap8-uart's); its results and "
                               "printf lines are recorded too, as cfkit console logs them."),
    gap8_baud: int = option(TRACK, "gap8_baud", "--gap8-baud", help="Baud rate of --gap8-console."),
) -> None:
    """Fly the tracking experiment (paper section V-E): the target flies a scripted trajectory, the observer keeps it
    centred by visual servoing on the network's detections, moving on the vertical plane orthogonal to its camera
    axis at constant yaw. Both land at the end, on Ctrl-C, on link loss, low battery, lost tracking, a geofence
    breach, or when the target stays lost; the observer hovers after 750 ms without a detection. Everything is
    recorded to MCAP, plus the predictions, the controller's state and the tracking error."""
    from cfkit.cli.flying import live_status, live_viewer, print_tracking, quiet_cflib, tracking_table
    from cfkit.flight.config import parse_bodies, parse_geofence
    from cfkit.track.config import TrackConfig, default_out
    from cfkit.track.fly_track import fly_track

    config = TrackConfig(
        target=target, observer=observer, camera=camera, mocap=mocap, out=out if out is not None else default_out(),
        model=model, mode=mode, int8=int8, blob=blob, trajectory=trajectory, duration_s=duration,
        distance_m=distance, height_m=height, amplitude_y_m=amplitude_y, amplitude_z_m=amplitude_z, period_s=period,
        time_constant_s=time_constant, min_confidence=min_confidence, tracker=tracker,
        track_accel_psd=track_accel, land_after_s=land_after,
        led_mode=led_mode, seed=seed, bodies=parse_bodies(bodies),
        geofence=parse_geofence(geofence) if geofence else None, simulated=simulated, calibration=calibration,
        environment=environment, connect_timeout_s=connect_timeout, gap8_console=gap8_console, gap8_baud=gap8_baud,
        options=effective_metadata(),
    )
    with live_viewer(rerun) as viewer, quiet_cflib(), live_status(tracking_table) as on_status:
        result = fly_track(config, listener=viewer, on_status=on_status)
    print_tracking(result)


def track_report_command(
    files: list[Path] = typer.Argument(..., help="fly-track recordings (MCAP)."),
    plot: Path = option(REPORT, "plot_path", "--plot", help="Figure to write (PNG); default <first file>.track.png."),
    json_out: Path = option(REPORT, "json_path", "--json", help="Also write the figures as JSON."),
    force: bool = option(REPORT, "force", "--force", help="Overwrite existing --plot and --json files."),
) -> None:
    """Print the mean and standard deviation of the observer's position error on its plane against the ideal
    trajectory, and the loop latency, of each run; write a plot of measured vs ideal y and z over time (as the
    paper's Fig. 7) and, given several runs, a comparison table."""
    from cfkit.track.report import track_report

    result = track_report(list(files), plot, json_out, force)
    for line in result.lines:
        typer.echo(line)
    if result.table:
        typer.echo("")
        typer.echo(result.table)
    typer.echo(f"wrote {result.plot}" + (f" and {result.json}" if result.json else ""))
