"""`cfkit record`: fly the scripted recording flight with two Crazyflies and record it (live figures on stderr)."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli import completion
from cfkit.cli.config import config_option, effective_metadata
from cfkit.cli.defaults import option

RECORD = "cfkit.record.config:RecordConfig"
EXAMPLE = ("Example: cfkit record --target radio://0/80/2M/E7E7E7E702 --observer radio://0/80/2M/E7E7E7E701 "
           "--camera tcp://192.168.4.1:5000 --mocap vicon://10.0.0.2 --bodies target=cf2,observer=cf1 "
           "--geofence -1.5,-1.5,0.3,1.5,1.5,1.8 --out seq-0001.mcap --duration 120 --seed 1")


def register(app: typer.Typer) -> None:
    app.command("record", epilog=EXAMPLE)(record_command)


def record_command(
    config_file: Path = config_option(),  # read by its callback, before the other options
    target: str = typer.Option(..., "--target", autocompletion=completion.drone_uris,
                               help="Target drone's cflib URI (radio://..., udp://..., serial://..., simlink://...)."),
    observer: str = typer.Option(..., "--observer", autocompletion=completion.drone_uris,
                                 help="Observer drone's cflib URI (the one with the AI-deck)."),
    camera: str = typer.Option(..., "--camera", autocompletion=completion.camera_uris,
                               help="AI-deck stream: tcp://HOST[:PORT]."),
    mocap: str = typer.Option(..., "--mocap", autocompletion=completion.mocap_uris,
                              help="Motion capture: vicon://HOST, optitrack://HOST, "
                              "qualisys://HOST[:PORT], vrpn://HOST[:PORT], mock, sim://HOST:PORT."),
    out: Path = typer.Option(..., "--out", help="MCAP file to write (never overwritten)."),
    duration: float = option(RECORD, "duration_s", "--duration", help="Length of the scripted flight, s."),
    led_mode: str = option(RECORD, "led_mode", "--led-mode", help="LED schedule: toggle, on, off or independent."),
    exposure: str = option(RECORD, "exposure", "--exposure", help="Exposure: dark, normal or bright (0-2). Set on "
                           "a simulated observer; recorded as given on a stock AI-deck (it has no such setting)."),
    seed: int = option(RECORD, "seed", "--seed", help="Seed of the flight plan and LED schedule."),
    bodies: str = typer.Option("target=target,observer=observer", "--bodies", show_default=False,
                               help="Rigid-body names in the motion capture, as target=NAME,observer=NAME "
                               "(default: the bodies named target and observer)."),
    geofence: str = option(RECORD, "geofence", "--geofence", help="Flight volume, six "
                           "comma-separated numbers: xmin, ymin, zmin, xmax, ymax, zmax (m, world); required "
                           "unless --mocap is the simulator's sim://, "
                           "which says where its room is."),
    calibration: Path = option(RECORD, "calibration", "--calibration", help="Camera calibration (YAML/JSON); "
                               "default: the nominal AI-deck one."),
    simulated: bool = option(RECORD, "simulated", "--simulated/--real", help="Mark the recording simulated or "
                             "real (default: simulated when --mocap is sim:// or a drone is simlink://)."),
    environment: str = option(RECORD, "environment", "--environment", help="Name of the room or lab, for the "
                              "metadata."),
    connect_timeout: float = option(RECORD, "connect_timeout_s", "--connect-timeout", help="Deadline of each "
                                    "link's connect, s."),
    rerun: str = typer.Option(None, "--rerun", help="Watch live in Rerun: 'serve' (web viewer on 127.0.0.1), a "
                              "FILE.rrd to write, or a running viewer's rerun+http://HOST:PORT/proxy URL."),
) -> None:
    """Fly and record one data-collection sequence with two Crazyflies.

    Check every link, take off both drones, fly the scripted target trajectory and observer motion with the LED
    schedule, record everything to one MCAP file and land both at the end, on Ctrl-C, on link loss, low battery,
    lost tracking or a geofence breach. A second Ctrl-C stops the motors at once. The file is valid whatever
    happens."""
    from cfkit.cli.flying import live_status, live_viewer, print_recording, quiet_cflib
    from cfkit.flight.config import parse_bodies, parse_geofence
    from cfkit.record.config import RecordConfig
    from cfkit.record.record import record

    config = RecordConfig(
        target=target, observer=observer, camera=camera, mocap=mocap, out=out, duration_s=duration,
        led_mode=led_mode, exposure=exposure, seed=seed, bodies=parse_bodies(bodies),
        geofence=parse_geofence(geofence) if geofence else None, simulated=simulated, calibration=calibration,
        environment=environment, connect_timeout_s=connect_timeout, options=effective_metadata(),
    )
    with live_viewer(rerun) as viewer, quiet_cflib(), live_status() as on_status:
        result = record(config, listener=viewer, on_status=on_status)
    print_recording(result)
