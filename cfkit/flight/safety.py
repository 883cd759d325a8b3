"""When a flight must land, decided from what the links report: pure logic, no I/O.

Every reason to stop ends in the same landing (`cfkit.flight.moves.land`); this module only names the reason
(`Abort`, raised as `AbortFlight` inside a flight's phases).
`SafetyMonitor` is fed observations with their (monotonic) times and answers with an `Abort` or None:

- low battery: a drone's voltage stays under `low_battery_v` for `low_battery_for_s` while flying (a dip
  under load is not a low battery);
- lost tracking: a flying drone missing from the motion capture for longer than `tracking_timeout_s`;
- geofence breach: a tracked position outside the box by more than the tolerance (below the floor cannot
  happen, so only the box's top and its sides count);
- link loss: no state from a drone for `telemetry_timeout_s` (a link that cflib reports dead is reported by
  the caller directly).

The approach (takeoff point to the plan's start) is checked here too: `plan_approach` orders the moves so
that the two drones never come closer than a separation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COMPLETED = "completed"
INTERRUPTED = "interrupted"
EMERGENCY = "emergency stop"
LINK_LOST = "link lost"
LOW_BATTERY = "low battery"
LOST_TRACKING = "lost tracking"
GEOFENCE = "geofence breach"
CAMERA_LOST = "camera lost"
TARGET_LOST = "target lost"  # fly-track: the observer's servo saw no confident detection for its landing timeout
FAILED = "failed"
REASONS = (COMPLETED, INTERRUPTED, EMERGENCY, LINK_LOST, LOW_BATTERY, LOST_TRACKING, GEOFENCE, CAMERA_LOST,
           TARGET_LOST, FAILED)


@dataclass(frozen=True)
class Abort:
    """Why a flight ends.

    Attributes:
        reason: one of `REASONS`.
        detail: one line for the user ("target: 3.05 V for 1.0 s, under 3.10 V").
        drone: the drone concerned, if one is.
    """

    reason: str
    detail: str = ""
    drone: str | None = None

    def __str__(self) -> str:
        return f"{self.reason}: {self.detail}" if self.detail else self.reason


class AbortFlight(Exception):
    """Raised inside a flight's phases to end it (and land) for `abort`'s reason."""

    def __init__(self, abort: Abort):
        super().__init__(str(abort))
        self.abort = abort


@dataclass(frozen=True)
class SafetyLimits:
    """The limits of a flight (see `RecordConfig` for their meaning)."""

    geofence_min: tuple[float, float, float]
    geofence_max: tuple[float, float, float]
    tolerance_m: float = 0.2
    low_battery_v: float = 3.1
    low_battery_for_s: float = 1.0
    tracking_timeout_s: float = 0.5
    telemetry_timeout_s: float = 1.5


def outside_geofence(limits: SafetyLimits, position: np.ndarray, floor: bool = False) -> bool:
    """Whether `position` (world, m) is further than the tolerance outside the box (sides and top; with `floor`
    also its bottom)."""
    p = np.asarray(position, dtype=float)
    lo = np.asarray(limits.geofence_min) - limits.tolerance_m
    hi = np.asarray(limits.geofence_max) + limits.tolerance_m
    if np.any(p[:2] < lo[:2]) or np.any(p > hi):
        return True
    return bool(floor and p[2] < lo[2])


class SafetyMonitor:
    """Watches both drones during a flight.

    Args:
        limits: the flight's limits.
        roles: the drones, by role.
    """

    def __init__(self, limits: SafetyLimits, roles: tuple[str, ...]):
        self.limits = limits
        self.roles = roles
        self.armed = False
        self._armed_at = 0.0
        self._seen: dict[str, tuple[np.ndarray, float]] = {}
        self._low_since: dict[str, float | None] = dict.fromkeys(roles)
        self._state_at: dict[str, float] = {}

    def arm(self, now: float) -> None:
        """The drones take off now: from here on tracking, battery and the geofence count."""
        self.armed = True
        self._armed_at = now
        for role in self.roles:
            self._state_at[role] = now

    def disarm(self) -> None:
        """Landing: nothing more to decide."""
        self.armed = False

    def pose(self, role: str, position: np.ndarray, now: float) -> None:
        """The motion capture saw `role` at `position` (any thread)."""
        self._seen[role] = (np.asarray(position, dtype=float), now)  # one assignment: safe across threads

    def last_seen(self, role: str) -> tuple[np.ndarray, float] | None:
        """Latest tracked position and its time, or None."""
        return self._seen.get(role)

    def state(self, role: str, battery_v: float | None, now: float) -> Abort | None:
        """A drone's state arrived (`battery_v`) or was stale (None)."""
        if battery_v is None:
            since = self._state_at.get(role)
            if self.armed and since is not None and now - since > self.limits.telemetry_timeout_s:
                return Abort(LINK_LOST, f"{role}: no state for {now - since:.1f} s", role)
            return None
        self._state_at[role] = now
        if not self.armed or battery_v >= self.limits.low_battery_v:
            self._low_since[role] = None
            return None
        since = self._low_since.get(role)
        if since is None:
            self._low_since[role] = since = now
        if now - since >= self.limits.low_battery_for_s:
            return Abort(LOW_BATTERY, f"{role}: {battery_v:.2f} V for {now - since:.1f} s, under "
                                      f"{self.limits.low_battery_v:.2f} V", role)
        return None

    def check(self, now: float) -> Abort | None:
        """Tracking and geofence of both drones at `now`."""
        if not self.armed:
            return None
        limits = self.limits
        for role in self.roles:
            seen = self._seen.get(role)
            since = max(self._armed_at, seen[1]) if seen is not None else self._armed_at
            if now - since > limits.tracking_timeout_s:
                return Abort(LOST_TRACKING, f"{role} not tracked for {now - since:.2f} s "
                                            f"(limit {limits.tracking_timeout_s:g} s)", role)
            if seen is not None and outside_geofence(limits, seen[0]):
                x, y, z = seen[0]
                return Abort(GEOFENCE, f"{role} at ({x:.2f}, {y:.2f}, {z:.2f}) m is outside the geofence "
                                       f"{_box(limits)}", role)
        return None


def _box(limits: SafetyLimits) -> str:
    lo, hi = limits.geofence_min, limits.geofence_max
    return f"x {lo[0]:g}..{hi[0]:g}, y {lo[1]:g}..{hi[1]:g}, z {lo[2]:g}..{hi[2]:g} m"


def describe_geofence(limits: SafetyLimits) -> str:
    """The box in words, for messages."""
    return _box(limits)


def _segment_point_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    ab = b - a
    denom = float(ab @ ab)
    s = 0.0 if denom == 0 else float(np.clip((p - a) @ ab / denom, 0.0, 1.0))
    return float(np.linalg.norm(a + s * ab - p))


def _together_clearance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    # Both move with the same minimum-jerk profile over the same time: at every instant each is at the same
    # fraction s of its straight path, so the gap is |(a0 - b0) + s ((a1 - a0) - (b1 - b0))|, closest at one s.
    d0, dd = a0 - b0, (a1 - a0) - (b1 - b0)
    denom = float(dd @ dd)
    s = 0.0 if denom == 0 else float(np.clip(-(d0 @ dd) / denom, 0.0, 1.0))
    return float(np.linalg.norm(d0 + s * dd))


MIN_SEPARATION_M = 0.22  # closest the two drones' centres may come, m (the plans and the approach)


def plan_approach(
    starts: dict[str, np.ndarray], goals: dict[str, np.ndarray], separation_m: float
) -> list[tuple[str, ...]] | None:
    """Order the straight moves of two drones from `starts` to `goals` so they stay `separation_m` apart.

    Returns:
        Stages of roles that move together, in order: `[("target", "observer")]` (both at once, same
        duration), or one at a time; None if no order keeps the separation.
    """
    roles = tuple(starts)
    a, b = roles
    if _together_clearance(starts[a], goals[a], starts[b], goals[b]) >= separation_m:
        return [(a, b)]
    for first, second in ((a, b), (b, a)):
        # `first` moves while `second` waits at its start, then `second` moves while `first` waits at its goal.
        if (_segment_point_distance(starts[first], goals[first], starts[second]) >= separation_m
                and _segment_point_distance(starts[second], goals[second], goals[first]) >= separation_m):
            return [(first,), (second,)]
    return None
