"""Before any two-drone flight: the links (`FlightPorts`), connecting them, and the checks every mission runs.

`connect` opens the target, the observer, the camera and the motion capture in that order, each with its own
deadline; the first that fails raises an error naming it. The checks confirm a camera frame of the
calibration's size, both rigid bodies tracked, a drone on the floor inside the geofence, unlocked, with enough
battery, and set the exposure where the camera has a parameter for it; a mission composes them with its own.
Nothing here moves a drone.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from cfkit.errors import CfkitError, ConfigError, DroneRefused, Interrupted, LinkLost, LinkTimeout
from cfkit.exposure import EXPOSURE_NAMES, exposure_index
from cfkit.flight.config import ROLES, FlightConfig
from cfkit.flight.control import FlightControl
from cfkit.flight.safety import SafetyLimits, describe_geofence, outside_geofence
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from cfkit.geometry.transforms import Transform
from cfkit.io.ports import Camera, CrazyflieLink, DroneState, Mocap

log = logging.getLogger(__name__)

EXPOSURE_PARAM = "camera.exposure"  # what the simulated observer's camera has; the stock AI-deck has none
ON_FLOOR_M = 0.15  # a drone higher than this (motion capture) before takeoff is not on the floor


@dataclass
class FlightPorts:
    """The four links of a flight, built but not opened (the flight opens and closes them); `camera` is None
    for a flight without a camera stream."""

    target: CrazyflieLink
    observer: CrazyflieLink
    camera: Camera | None
    mocap: Mocap

    def link(self, role: str) -> CrazyflieLink:
        return self.target if role == "target" else self.observer


def make_ports(config: FlightConfig) -> FlightPorts:
    """The adapters for the configured URIs (nothing is opened).

    Raises:
        ConfigError: a malformed URI (the message lists the accepted forms).
    """
    from cfkit.io.crazyflie import CflibLink
    from cfkit.io.uris import open_camera, open_mocap

    camera = open_camera(config.camera) if config.camera else None
    return FlightPorts(CflibLink(config.target), CflibLink(config.observer), camera, open_mocap(config.mocap))


def named(role: str, exc: CfkitError) -> CfkitError:
    """The same error with the drone's role in its message (`target Crazyflie at ...`); the camera's and the
    motion capture's messages name them already."""
    if role not in ROLES:
        return exc
    if isinstance(exc, LinkTimeout):
        return LinkTimeout(f"{role} {exc.what}", exc.uri, exc.timeout_s, exc.hint)
    if isinstance(exc, LinkLost):
        return LinkLost(f"{role} {exc.what}", exc.uri, exc.reason)
    if isinstance(exc, DroneRefused):
        return DroneRefused(f"{role} {exc.what}", exc.uri, exc.command, exc.reason)
    return type(exc)(f"{role}: {exc}") if type(exc) is ConfigError else exc


def not_interrupted(control: FlightControl) -> None:
    """Raise `Interrupted` if a stop was asked for (before anything flies)."""
    if control.stop_requested:
        raise Interrupted(f"interrupted before takeoff ({control.why}); nothing flew")


def connect(ports: FlightPorts, config: FlightConfig, control: FlightControl, opened: list) -> None:
    """Open every link in turn (appending each to `opened`, for the caller to close); a missing camera is skipped.

    Raises:
        LinkTimeout: a link did not answer (named: `target Crazyflie at ...`, `AI-deck camera at ...`).
        ConfigError: a link's URI was refused by its driver.
        Interrupted: a stop was asked for.
    """
    steps = (("target", ports.target), ("observer", ports.observer), ("camera", ports.camera),
             ("mocap", ports.mocap))
    for role, port in steps:
        if port is None:
            continue
        not_interrupted(control)
        log.info("connecting the %s at %s", role, port.uri)
        try:
            port.open(config.connect_timeout_s)
        except CfkitError as exc:
            raise named(role, exc) from None
        opened.append(port)
    not_interrupted(control)


def load_calibration(config: FlightConfig) -> CameraCalibration:
    """The camera calibration of `config.calibration`, else the nominal AI-deck one (with a warning on hardware)."""
    if config.calibration is not None:
        return CameraCalibration.load(config.calibration)
    if not config.is_simulated:
        log.warning("no --calibration: using the nominal AI-deck calibration; calibrate your camera")
    return CameraCalibration.aideck()


def check_camera(camera: Camera, calibration: CameraCalibration, config: FlightConfig) -> None:
    """A first frame arrives, of the calibration's size.

    Raises:
        LinkTimeout: no frame within `connect_timeout_s`.
        ConfigError: another frame size.
    """
    frame = camera.read(config.connect_timeout_s)
    height, width = frame.image.shape[:2]
    if (width, height) != (calibration.width, calibration.height):
        raise ConfigError(f"the camera at {config.camera} sends {width}x{height} frames but the calibration is "
                          f"for {calibration.width}x{calibration.height}")


def flight_limits(config: FlightConfig, mocap: Mocap) -> SafetyLimits:
    """The geofence (`config.geofence`, else the simulated room's, from the motion capture's hello) and limits.

    Raises:
        ConfigError: no geofence given and the motion capture does not say where its room is.
    """
    info = getattr(mocap, "info", {}) or {}
    if config.geofence is not None:
        fence_min, fence_max = tuple(config.geofence[:3]), tuple(config.geofence[3:])
    elif "flight_min" in info and "flight_max" in info:
        fence_min, fence_max = tuple(info["flight_min"]), tuple(info["flight_max"])
    else:
        raise ConfigError(f"the motion capture at {config.mocap} does not say where its room is: give --geofence")
    return SafetyLimits(fence_min, fence_max, config.geofence_tolerance_m, config.low_battery_v,
                        config.low_battery_for_s, config.tracking_timeout_s, config.telemetry_timeout_s)


def first_poses(mocap: Mocap, config: FlightConfig, control: FlightControl) -> dict[str, np.ndarray]:
    """Both bodies' positions, waiting until each was seen (`connect_timeout_s`)."""
    bodies = config.bodies
    found: dict[str, np.ndarray] = {}
    seen: set[str] = set()
    deadline = control.clock.monotonic() + config.connect_timeout_s
    while len(found) < len(ROLES):
        not_interrupted(control)
        remaining = deadline - control.clock.monotonic()
        try:
            if remaining <= 0:
                raise LinkTimeout("motion capture", config.mocap, config.connect_timeout_s)
            frame = mocap.read(min(remaining, 1.0))
        except LinkTimeout:
            if control.clock.monotonic() < deadline:
                continue
            missing = [f"{bodies[r]!r} ({r})" for r in ROLES if r not in found]
            raise ConfigError(f"the motion capture at {config.mocap} does not track {' and '.join(missing)}; "
                              f"bodies seen: {', '.join(sorted(seen)) or 'none'} (see --bodies)") from None
        seen.update(frame.bodies)
        for role in ROLES:
            body = frame.bodies.get(bodies[role])
            if body is not None:
                found[role] = np.asarray(body.position, float)
    return found


def check_drone(role: str, link: CrazyflieLink, position: np.ndarray, limits: SafetyLimits,
                config: FlightConfig) -> DroneState:
    """One drone ready to take off: unlocked, charged, on the floor inside the geofence; returns its state."""
    what = f"{role} Crazyflie"
    try:
        state = link.state()
    except CfkitError as exc:
        raise named(role, exc) from None
    if state.is_locked_or_crashed:
        raise DroneRefused(what, link.uri, "take off", "it is locked or crashed (restart it)")
    if state.battery_v < config.min_takeoff_battery_v:
        raise DroneRefused(what, link.uri, "take off", f"its battery is at {state.battery_v:.2f} V, under "
                                                      f"{config.min_takeoff_battery_v:.2f} V (charge it)")
    if position[2] > ON_FLOOR_M:
        raise DroneRefused(what, link.uri, "take off",
                           f"the motion capture sees it {position[2]:.2f} m up; start from the floor")
    if outside_geofence(limits, position):
        raise ConfigError(f"the {role} stands at ({position[0]:.2f}, {position[1]:.2f}) m, outside the geofence "
                          f"{describe_geofence(limits)}")
    return state


@dataclass(frozen=True)
class Surroundings:
    """What the first checks before flight saw.

    Attributes:
        calibration: the observer camera's calibration.
        T_body_camera: its extrinsics.
        poses: role -> position before takeoff (motion capture), m.
        limits: geofence and safety limits.
    """

    calibration: CameraCalibration
    T_body_camera: Transform
    poses: dict[str, np.ndarray]
    limits: SafetyLimits


def check_surroundings(ports: FlightPorts, config: FlightConfig, control: FlightControl) -> Surroundings:
    """The camera's first frame against its calibration (when there is a camera), both bodies tracked, the
    flight's limits."""
    calibration = load_calibration(config)
    if ports.camera is not None:
        check_camera(ports.camera, calibration, config)
    poses = first_poses(ports.mocap, config, control)
    return Surroundings(calibration, camera_extrinsics(), poses, flight_limits(config, ports.mocap))


def check_drones(ports: FlightPorts, surroundings: Surroundings, config: FlightConfig,
                 min_separation_m: float) -> dict[str, DroneState]:
    """Each drone ready to take off (`check_drone`), and the two at least `min_separation_m` apart."""
    poses = surroundings.poses
    states = {role: check_drone(role, ports.link(role), poses[role], surroundings.limits, config) for role in ROLES}
    apart = float(np.linalg.norm(poses["target"][:2] - poses["observer"][:2]))
    if apart < min_separation_m:
        raise ConfigError(f"the drones stand {apart:.2f} m apart; place them at least {min_separation_m:g} m apart")
    return states


def environment_of(config: FlightConfig, mocap: Mocap) -> str:
    """The room or lab for the metadata: the configured one, else what the motion capture says."""
    info = getattr(mocap, "info", {}) or {}
    return config.environment or str(info.get("environment", ""))


def set_exposure(observer: CrazyflieLink, exposure: str | None) -> str:
    """Use the exposure setting: set it on a camera that has the parameter, else only a label; returns its name."""
    try:
        current = observer.get_param(EXPOSURE_PARAM)
    except ConfigError:
        current = None
    if exposure is None:
        return EXPOSURE_NAMES[min(int(float(current)), 2)] if current is not None else "unknown"
    index = exposure_index(exposure)
    name = EXPOSURE_NAMES[index]
    if current is None:
        log.warning("the observer has no %s parameter (the stock AI-deck has none): recording exposure %r as "
                    "given; set it on the camera yourself", EXPOSURE_PARAM, name)
        return name
    try:
        observer.set_param(EXPOSURE_PARAM, index)
    except CfkitError as exc:
        raise named("observer", exc) from None
    return name
