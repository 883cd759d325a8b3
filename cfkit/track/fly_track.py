"""`cfkit fly-track`: the paper's in-field experiment (section V-E) as one flight.

The target flies a scripted trajectory on a vertical plane; the observer, using the network's position
estimates as feedback, moves on its own plane (orthogonal to its camera axis, at constant yaw) to keep the
target centred. A mission (`cfkit.track.mission.TrackMission`) on the two-drone flight platform that
`cfkit record` flies on too (`cfkit.flight`): the same connects and checks, threads (camera, motion capture
fed to the estimators, LEDs), safety monitor, Ctrl-C handling, live status, recording contract and one
landing path. The ground loop is `cfkit.track.ground`, the onboard app's driver `cfkit.track.onboard`.

What `fly_track(config)` does, in order:

1. Checks every local input (the output file, the calibration, ground mode's network), then connects every
   link (target, observer, camera, motion capture; onboard mode may go without a camera).
2. Checks before flight as `cfkit record` does (frames of the calibration's size, both bodies tracked, both
   drones on the floor inside the geofence, unlocked, charged, apart), plans the experiment in the room
   (`cfkit.track.plan`), warms the network up (ground mode) or finds the servo app's parameters (onboard).
3. Opens the file, starts the threads, resets the estimators from the motion capture.
4. Takes off both drones and moves them to their starts: the observer on its plane at the plan's yaw, the
   target `distance_m` ahead of its camera, on the servo's target pixel.
5. Engages the servo (`settle_s` with the target still), then streams the target's trajectory at
   `setpoint_hz` for `duration_s`.
   - ground: camera frames -> the network (float or int8 reference) on a worker thread -> the servo
     controller (`cfkit.track.servo`) -> the observer's setpoints over cflib at once; every frame's capture
     -> setpoint-sent latency is recorded; the controller is also updated at `setpoint_hz` between frames
     (hover after 750 ms without a confident detection);
   - onboard: `cfkservo.*` parameters set and `cfkservo.enable = 1`; the observer's own apps detect and
     steer; its `cfkservo` logs are recorded as the controller state and the predictions.
6. Lands both through the one landing path: at the end, on Ctrl-C, link loss, low battery, lost tracking, a
   geofence breach, the camera gone, or when the servo gives up on a target it lost (`target lost`).

Besides the recording contract, the file holds `/observer/prediction`, `/observer/servo` and `/track/error`
(the observer against its ideal position on the plane, at `setpoint_hz`), and the `cfkit.track` metadata
(the plan, the mode, the network, the controller's parameters, and at the end the figures).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable

from cfkit.flight.control import FlightControl, handle_interrupts
from cfkit.flight.flight import Flight, check_local_inputs
from cfkit.flight.preflight import FlightPorts, make_ports
from cfkit.flight.status import FlightListener, FlightStatus
from cfkit.track.config import TrackConfig
from cfkit.track.inference import FramePredictor, make_predictor
from cfkit.track.listener import TrackListener
from cfkit.track.mission import TrackMission
from cfkit.track.result import TrackResult


def fly_track(
    config: TrackConfig,
    ports: FlightPorts | None = None,
    *,
    predictor: FramePredictor | None = None,
    listener: FlightListener | None = None,
    on_status: Callable[[FlightStatus], None] | None = None,
    control: FlightControl | None = None,
) -> TrackResult:
    """Fly one tracking experiment and record it (see the module docstring for the steps).

    Args:
        config: the flight.
        ports: the links, built but not opened (default: `make_ports(config)`); always closed on return.
        predictor: ground mode: the network on the frames (default: `make_predictor` from `config.model`, loaded
            before any link opens).
        listener: gets every frame (with the prediction), pose, LED command, setpoint and the tracking figures
            as they are recorded (a live viewer).
        on_status: gets `TrackStatus` figures a few times a second, from the flight's control thread.
        control: to stop the flight from another thread; SIGINT and SIGTERM are routed to it while this runs
            in the main thread.

    Returns:
        How it went; a flight that ended early (safety landing, Ctrl-C, target lost) still returns, with its
        reason.

    Raises:
        ConfigError: bad configuration or a failed check before flight.
        InputError: the network or the calibration cannot be loaded (checked before any link opens).
        LinkTimeout: a link did not answer.
        DroneRefused: a drone refused to fly.
        OutputExists: `config.out` exists.
        Interrupted: Ctrl-C before anything flew.
    """
    calibration = check_local_inputs(config)
    if config.mode == "ground" and predictor is None:  # a bad --model fails here, before any link opens
        predictor = make_predictor(config.model, (calibration.height, calibration.width), config.int8, config.blob)
    with contextlib.ExitStack() as stack:
        console = None
        if config.gap8_console:  # a wrong port fails here too, before any link opens
            from cfkit.deploy.console import open_port

            console = stack.enter_context(open_port(config.gap8_console, config.gap8_baud))
        ports = ports or make_ports(config)
        control = control or FlightControl()
        view = TrackListener(listener, config.mode == "ground") if listener is not None else None
        with handle_interrupts(control):
            mission = TrackMission(config, predictor, show=view is not None, console=console)
            flight = Flight(config, mission, ports, view, on_status, control)
            flight.run()
            return mission.result(flight)
