"""The decisions behind every safety landing, and the approach's ordering, without any link."""

import numpy as np
import pytest

from cfkit.flight.safety import (
    GEOFENCE,
    LINK_LOST,
    LOST_TRACKING,
    LOW_BATTERY,
    SafetyLimits,
    SafetyMonitor,
    outside_geofence,
    plan_approach,
)

LIMITS = SafetyLimits((-2.0, -1.5, 0.3), (2.0, 1.5, 1.8), tolerance_m=0.2, low_battery_v=3.1, low_battery_for_s=1.0,
                      tracking_timeout_s=0.5, telemetry_timeout_s=1.5)
ROLES = ("target", "observer")


def armed_monitor(now=10.0):
    monitor = SafetyMonitor(LIMITS, ROLES)
    monitor.arm(now)
    for role in ROLES:
        monitor.pose(role, np.array([0.0, 0.0, 1.0]), now)
    return monitor


def test_nothing_is_decided_on_the_ground():
    monitor = SafetyMonitor(LIMITS, ROLES)
    assert monitor.state("target", 2.9, 0.0) is None  # a low battery is the preflight check's business
    assert monitor.check(100.0) is None  # never tracked, but not flying either


def test_a_dip_under_load_is_not_a_low_battery_but_a_lasting_one_is():
    monitor = armed_monitor()
    assert monitor.state("target", 3.05, 10.0) is None
    assert monitor.state("target", 3.05, 10.9) is None
    assert monitor.state("target", 3.20, 11.0) is None  # recovered: the clock restarts
    assert monitor.state("target", 3.05, 11.5) is None
    abort = monitor.state("target", 3.04, 12.6)
    assert abort.reason == LOW_BATTERY and abort.drone == "target" and "3.04 V" in abort.detail


def test_tracking_lost_for_longer_than_the_timeout():
    monitor = armed_monitor()
    monitor.pose("target", np.array([0.0, 0.0, 1.0]), 10.4)
    monitor.pose("observer", np.array([0.5, 0.0, 1.0]), 10.45)
    assert monitor.check(10.85) is None  # both seen within 0.5 s
    abort = monitor.check(10.95)
    assert abort.reason == LOST_TRACKING and abort.drone == "target"


def test_tracking_counts_from_takeoff_not_from_the_last_pose_on_the_ground():
    monitor = SafetyMonitor(LIMITS, ROLES)
    for role in ROLES:
        monitor.pose(role, np.array([0.0, 0.0, 0.0]), 0.0)
    monitor.arm(50.0)
    assert monitor.check(50.4) is None
    assert monitor.check(50.6).reason == LOST_TRACKING


@pytest.mark.parametrize(("position", "outside"), [
    ((0.0, 0.0, 1.0), False),
    ((2.15, 0.0, 1.0), False),  # within the tolerance
    ((2.25, 0.0, 1.0), True),
    ((0.0, -1.75, 1.0), True),
    ((0.0, 0.0, 2.05), True),
    ((0.0, 0.0, 0.0), False),  # the floor is below the box, not a breach
])
def test_geofence_sides_and_top_count_with_a_tolerance(position, outside):
    assert outside_geofence(LIMITS, np.array(position)) is outside
    monitor = armed_monitor()
    monitor.pose("observer", np.array(position), 10.1)
    abort = monitor.check(10.2)
    assert (abort is not None and abort.reason == GEOFENCE and abort.drone == "observer") is outside


def test_silent_telemetry_is_a_lost_link():
    monitor = armed_monitor()
    assert monitor.state("observer", 3.9, 10.0) is None
    assert monitor.state("observer", None, 11.0) is None
    abort = monitor.state("observer", None, 11.6)
    assert abort.reason == LINK_LOST and abort.drone == "observer"


def test_approach_moves_together_when_the_paths_stay_apart():
    starts = {"target": np.array([1.0, 0.0, 1.0]), "observer": np.array([-1.0, 0.0, 1.0])}
    goals = {"target": np.array([1.0, 1.0, 1.0]), "observer": np.array([-1.0, 1.0, 1.0])}
    assert plan_approach(starts, goals, 0.4) == [("target", "observer")]


def test_approach_moves_one_at_a_time_when_moving_together_would_collide():
    # Crossing paths: moving together they meet at the origin; one after the other they stay 1 m apart.
    starts = {"target": np.array([0.0, -1.0, 1.0]), "observer": np.array([-1.0, 0.0, 1.0])}
    goals = {"target": np.array([0.0, 1.0, 1.0]), "observer": np.array([1.0, 0.0, 1.0])}
    assert plan_approach(starts, goals, 0.4) == [("target",), ("observer",)]


def test_approach_is_refused_when_no_order_keeps_them_apart():
    starts = {"target": np.array([1.0, 0.0, 1.0]), "observer": np.array([-1.0, 0.0, 1.0])}
    goals = {"target": np.array([-1.0, 0.0, 1.0]), "observer": np.array([1.0, 0.0, 1.0])}
    assert plan_approach(starts, goals, 0.4) is None
