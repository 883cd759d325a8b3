"""The high-level commander's planner: smooth segments from the current state to a goal.

Each takeoff, land or go_to becomes one quintic polynomial per axis (x, y, z, yaw) that starts at the
current position, velocity and acceleration and ends at the goal at rest (zero velocity and acceleration):
the minimum-jerk segment with those boundary conditions. The firmware uses a 7th-order polynomial that
also zeroes jerk at the ends; seen from outside both are the smooth, overshoot-free moves cflib documents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cfkit.angles import wrap_angle

MIN_DURATION_S = 0.05


@dataclass(frozen=True)
class Goal:
    """Where the segment is at one instant: position (m), velocity (m/s), yaw (rad), yaw rate (rad/s)."""

    position: np.ndarray
    velocity: np.ndarray
    yaw: float
    yaw_rate: float


class Segment:
    """One minimum-jerk (or linear) move over `duration_s` starting at `start_s`.

    Args:
        start_s: start time, s (simulation clock).
        duration_s: length of the move, s (at least 50 ms).
        position: `(3,)` current position, m.
        velocity: `(3,)` current velocity, m/s.
        acceleration: `(3,)` current acceleration, m/s^2.
        yaw: current yaw, rad.
        goal_position: `(3,)` final position, m.
        goal_yaw: final yaw, rad (reached along the shorter way round).
        linear: a straight line at constant speed instead (cflib's `go_to(..., linear=True)`).
    """

    def __init__(
        self,
        start_s: float,
        duration_s: float,
        position: np.ndarray,
        velocity: np.ndarray,
        acceleration: np.ndarray,
        yaw: float,
        goal_position: np.ndarray,
        goal_yaw: float,
        linear: bool = False,
    ):
        self.start_s = float(start_s)
        self.duration_s = max(MIN_DURATION_S, float(duration_s)) if math.isfinite(duration_s) else MIN_DURATION_S
        self.goal_position = np.asarray(goal_position, dtype=float)
        self.goal_yaw = wrap_angle(goal_yaw)
        start = np.append(np.asarray(position, dtype=float), yaw)
        end = np.append(self.goal_position, yaw + wrap_angle(goal_yaw - yaw))
        v0 = np.append(np.asarray(velocity, dtype=float), 0.0)
        a0 = np.append(np.asarray(acceleration, dtype=float), 0.0)
        T = self.duration_s
        if linear:
            self._coeffs = np.stack([start, (end - start) / T, *np.zeros((4, 4))])
            return
        # p(t) = c0 + c1 t + ... + c5 t^5; c0..c2 from the start state, c3..c5 make the end state exact.
        low = np.stack([start, v0, a0 / 2])
        lhs = np.array([[T**3, T**4, T**5], [3 * T**2, 4 * T**3, 5 * T**4], [6 * T, 12 * T**2, 20 * T**3]])
        rhs = np.stack([end - (low[0] + low[1] * T + low[2] * T**2), -(low[1] + 2 * low[2] * T), -2 * low[2]])
        high = np.linalg.solve(lhs, rhs)
        self._coeffs = np.concatenate([low, high])  # (6, 4)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def finished(self, now_s: float) -> bool:
        return now_s >= self.end_s

    def evaluate(self, now_s: float) -> Goal:
        """The planned state at `now_s` (the goal at rest once the segment is over)."""
        t = min(max(now_s - self.start_s, 0.0), self.duration_s)
        powers = np.array([1.0, t, t**2, t**3, t**4, t**5])
        d_powers = np.array([0.0, 1.0, 2 * t, 3 * t**2, 4 * t**3, 5 * t**4])
        p = powers @ self._coeffs
        v = d_powers @ self._coeffs
        return Goal(p[:3], v[:3], wrap_angle(float(p[3])), float(v[3]))
