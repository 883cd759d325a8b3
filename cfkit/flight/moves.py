"""The moves every mission builds its flight from: prepare, take off, approach, and the one way down (`land`).

Each move runs on a `Flight` (its links, streams, recorder and state), calls `flight.check()` at least once per
control cycle and ends the flight with `AbortFlight` when it does not finish in time. `land` is the only
landing path, whatever ended the flight.
"""

from __future__ import annotations

import contextlib
import logging
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np

from cfkit.angles import wrap_angle
from cfkit.errors import CfkitError, ConfigError, LinkLost
from cfkit.flight.config import ROLES
from cfkit.flight.preflight import named
from cfkit.flight.safety import EMERGENCY, FAILED, Abort, AbortFlight

if TYPE_CHECKING:  # the runner imports this module for `land`
    from cfkit.flight.flight import Flight

log = logging.getLogger(__name__)

LANDED_M = 0.05  # a drone lower than this (state estimate) after its landing has landed
LAND_MARGIN_S = 0.3  # the firmware times a landing from the command's arrival: the link's delay, with margin
AT_GOAL_M = 0.1  # takeoff and approach are done when every drone is this close to its goal
ESTIMATE_AGREES_M = 0.1  # after the reset, the estimate must be this close to the motion capture
YAW_RATE_RAD_S = 1.0  # for the approach's duration
MIN_MOVE_S = 1.0  # shortest takeoff, approach or landing
PHASE_MARGIN_S = 3.0  # a takeoff or approach not done this long after its duration has failed
PAIRED_RISE_M = 0.05  # a body this much above where it stood was lifted by the drone that took off


def prepare(flight: Flight, first_led: int | None) -> None:
    """Estimators reset from the motion capture and checked against it; the first LED command."""
    streams = flight.streams
    flight.wait_until(lambda: all(role in streams.poses for role in ROLES), flight.config.connect_timeout_s,
                      "the motion capture did not track both drones")
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="cfkit-flight-reset") as pool:
        futures = {role: pool.submit(_reset_estimator, flight, role) for role in ROLES}
        flight.wait_until(lambda: all(f.done() for f in futures.values()), 15.0, "the estimator reset did not end")
    for role, future in futures.items():
        error = future.exception()
        if isinstance(error, CfkitError):
            raise AbortFlight(Abort(FAILED, str(named(role, error)), role))
        if error is not None:
            raise error

    def gap(role: str) -> float:
        return float(np.linalg.norm(flight.position(role) - streams.poses[role][0]))

    try:
        flight.wait_until(lambda: all(gap(role) < ESTIMATE_AGREES_M for role in ROLES), 2.0, "")
    except AbortFlight as exc:
        if exc.abort.reason != FAILED:
            raise
        worst = max(ROLES, key=gap)
        raise AbortFlight(Abort(FAILED, f"the {worst}'s estimate is {gap(worst):.2f} m from its motion-capture pose "
                                        "after the reset (wrong --bodies, or the motion capture's frame?)",
                                worst)) from None
    if first_led is not None:
        # The LEDs in their first state before takeoff, so every frame has a known LED state.
        streams.led(first_led)
        streams.wait_led(1, 3.0)


def _reset_estimator(flight: Flight, role: str) -> None:
    """Kalman estimator (the one that takes external poses; a deck-less Crazyflie picks another by itself),
    the high-level commander on (a no-op on current firmware), then a reset from the motion-capture position."""
    link = flight.links[role]
    position = flight.streams.poses[role][0]
    settings = {"stabilizer.estimator": 2, "commander.enHighLevel": 1,
                **{f"kalman.initial{axis}": float(v) for axis, v in zip("XYZ", position, strict=True)}}
    for name, value in settings.items():
        with contextlib.suppress(ConfigError):  # not every firmware has every one of them
            link.set_param(name, value)
    link.reset_estimator()


def takeoff(flight: Flight, heights: dict[str, float]) -> None:
    """High-level takeoff of both drones to their heights (m), at `takeoff_speed_m_s`, one after the other: each
    drone's first centimetres must lift its own motion-capture body (`check_pairing`) before the next one goes."""
    flight.phase = "takeoff"
    duration = max(MIN_MOVE_S, max(heights.values()) / flight.config.takeoff_speed_m_s)
    flight.monitor.arm(flight.clock.monotonic())
    floor = {role: pose[0].copy() for role, pose in flight.streams.poses.items()}
    for i, role in enumerate(ROLES):
        flight.airborne[role] = True  # from the command on, whatever happens ends in a landing
        flight.command(role, "TAKEOFF", lambda link, role=role: link.takeoff(heights[role], duration),
                       np.array([*flight.position(role)[:2], heights[role]]), duration_s=duration)
        check_pairing(flight, role, ROLES[i + 1:], floor, duration + PHASE_MARGIN_S)
    began = flight.clock.monotonic()

    def up() -> bool:
        return (flight.clock.monotonic() - began >= duration
                and all(abs(flight.position(role)[2] - heights[role]) < AT_GOAL_M for role in ROLES))

    flight.wait_until(up, duration + PHASE_MARGIN_S, "the drones did not reach their takeoff height")


def check_pairing(flight: Flight, role: str, grounded: tuple[str, ...], floor: dict[str, np.ndarray],
                  timeout_s: float) -> None:
    """After `role`'s takeoff command: its body rises and the bodies of the drones still `grounded` do not.

    A drone flies on the poses of the body it is paired with; paired with the other's (URIs or `--bodies`
    swapped), it would climb on a body that does not move until the geofence. The first body to rise
    `PAIRED_RISE_M` names the drone that took off.

    Raises:
        AbortFlight: `FAILED`, naming the swap, or that `role`'s body did not rise within `timeout_s`.
    """
    config = flight.config

    def risen(r: str) -> bool:
        pose = flight.streams.poses.get(r)
        return pose is not None and pose[0][2] - floor[r][2] > PAIRED_RISE_M

    def lifted() -> bool:
        for other in grounded:
            if risen(other):
                raise AbortFlight(Abort(FAILED, f"the takeoff of the {role} at {getattr(config, role)} lifted the "
                                                f"body {config.bodies[other]!r}, not {config.bodies[role]!r}: "
                                                f"--target and --observer are swapped, or --bodies is", role))
        return risen(role)

    flight.wait_until(lifted, timeout_s, f"the {role}'s takeoff did not lift its body {config.bodies[role]!r} "
                                         f"(check --{role} and --bodies)")


def approach(flight: Flight, goals: dict[str, tuple[np.ndarray, float]], stages: list[tuple[str, ...]]) -> None:
    """High-level moves of the drones to their goals (position m, yaw rad), stage by stage."""
    flight.phase = "approach"
    for stage in stages:
        began = flight.clock.monotonic()
        duration = MIN_MOVE_S
        for role in stage:
            position, yaw = goals[role]
            distance = float(np.linalg.norm(position - flight.position(role)))
            state = flight.states.get(role)
            turn = abs(wrap_angle(yaw - state.yaw)) if state is not None else np.pi
            duration = max(duration, distance / flight.config.approach_speed_m_s, turn / YAW_RATE_RAD_S)
        for role in stage:
            position, yaw = goals[role]
            flight.command(role, "GO_TO", lambda link, p=position, y=yaw, d=duration: link.go_to(p, y, d),
                           position, yaw, duration)

        def there(stage=stage, began=began, duration=duration) -> bool:
            return (flight.clock.monotonic() - began >= duration
                    and all(np.linalg.norm(flight.position(r) - goals[r][0]) < AT_GOAL_M for r in stage))

        flight.wait_until(there, duration + PHASE_MARGIN_S, f"the {' and '.join(stage)} did not reach the start")


def land(flight: Flight) -> None:
    """Land every drone that flew, whatever ended the flight (the only landing path)."""
    abort = flight.abort or Abort(FAILED, "unknown")
    flight.phase = "landing"
    if flight.monitor is not None:
        flight.monitor.disarm()
    flying = [role for role in ROLES if flight.airborne[role] and role not in flight.lost]
    if not flying:
        return
    log.info("landing (%s)", abort)
    control = flight.control
    if control.emergency or abort.reason == EMERGENCY:
        _stop_motors(flight, flying)
        return
    durations: dict[str, float] = {}
    for role in flying:
        durations.update(_send_land(flight, role))
    began = flight.clock.monotonic()
    longest = max(durations.values(), default=0.0)
    deadline = began + longest + flight.config.land_timeout_s
    pending = set(durations)
    resent = False
    while pending:
        now = flight.clock.monotonic()
        flight.poll(now)
        flight.publish_status(now)
        for role in list(pending):
            if role in flight.lost:
                pending.discard(role)
            elif now - began >= durations[role] + LAND_MARGIN_S and flight.position(role)[2] < LANDED_M:
                pending.discard(role)
                flight.landed[role] = True
        if not pending:
            break
        if control.emergency:
            _stop_motors(flight, sorted(pending))
            break
        if not resent and now > began + longest + 1.0:
            resent = True  # a landing command that did not take (lost on the way): once more
            for role in pending:
                log.warning("the %s is still %.2f m up: landing again", role, flight.position(role)[2])
                _send_land(flight, role)
        if now > deadline:
            log.warning("the %s did not land within %.1f s: stopping the motors", " and ".join(sorted(pending)),
                        deadline - began)
            _stop_motors(flight, sorted(pending))
            break
        control.wait_emergency(0.02)


def _send_land(flight: Flight, role: str) -> dict[str, float]:
    link = flight.links[role]
    height = float(flight.position(role)[2])
    if not np.isfinite(height):
        seen = flight.streams.poses.get(role) if flight.streams is not None else None
        height = float(seen[0][2]) if seen is not None else 1.0
    duration = float(np.clip(height / flight.config.land_speed_m_s, MIN_MOVE_S, 8.0))
    try:
        flight.mission.before_land(flight, role)
        link.send_notify_setpoint_stop()  # hand control back from the setpoint stream to the high-level commander
    except LinkLost as exc:
        flight.mark_lost(role, exc.reason or str(exc))
        return {}
    position = flight.position(role).copy()
    position[2] = 0.0
    flight.command(role, "LAND", lambda link: link.land(duration), position, duration_s=duration)
    return {} if role in flight.lost else {role: duration}


def _stop_motors(flight: Flight, roles: list[str]) -> None:
    for role in roles:
        # After notify-setpoint-stop the high-level commander has the priority, so its stop reaches the motors.
        flight.command(role, "STOP", lambda link: (link.send_notify_setpoint_stop(), link.stop()),
                       flight.position(role))
