"""Angle arithmetic shared by the flight logic and the simulator."""

from __future__ import annotations

import math


def wrap_angle(angle: float) -> float:
    """`angle` (rad) in [-pi, pi)."""
    return float((angle + math.pi) % (2 * math.pi) - math.pi)
