import itertools

import numpy as np
import pytest

from cfkit.errors import ConfigError
from cfkit.flight.led_schedule import make_schedule
from cfkit.geometry import CameraCalibration, camera_extrinsics
from cfkit.leds import ALL_OFF, ALL_ON, led_states
from cfkit.record.plan import FlightPlan, PlanConfig

CAL = CameraCalibration.aideck()
FENCE = dict(geofence_min=(-3.5, -2.7, 0.3), geofence_max=(3.5, 2.7, 2.0))


@pytest.fixture(scope="module")
def plan():
    return FlightPlan(PlanConfig(duration_s=60.0, **FENCE), CAL, camera_extrinsics(), np.random.default_rng(4))


def sample(plan, dt=0.05):
    times = np.arange(0, plan.config.duration_s, dt)
    target = [plan.target_setpoint(t) for t in times]
    observer = [plan.observer_setpoint(t) for t in times]
    return times, target, observer


def test_plan_is_smooth_within_limits_and_inside_the_geofence(plan):
    cfg = plan.config
    _, target, observer = sample(plan)
    positions = np.array([s.position for s in target])
    speeds = np.linalg.norm([s.velocity for s in target], axis=1)
    assert speeds.max() <= cfg.target_max_speed_m_s + 1e-6
    accel = np.linalg.norm(np.diff([s.velocity for s in target], axis=0), axis=1) / 0.05
    assert accel.max() <= cfg.target_max_accel_m_s2 * 1.05  # finite differences of a smooth profile
    np.testing.assert_allclose(np.diff(positions, axis=0), np.array([s.velocity for s in target])[:-1] * 0.05,
                               atol=0.01)  # velocity feed-forward is the derivative of the position
    for points in (positions, np.array([s.position for s in observer])):
        assert np.all(points >= np.array(cfg.geofence_min) - 1e-9)
        assert np.all(points <= np.array(cfg.geofence_max) + 1e-9)
    observer_speed = np.linalg.norm([s.velocity for s in observer], axis=1)
    assert observer_speed.max() <= cfg.observer_max_speed_m_s + 1e-6
    yaw_rate = np.abs(np.diff([s.yaw for s in observer])) / 0.05
    assert yaw_rate.max() <= cfg.observer_max_yaw_rate_rad_s * 1.05
    assert np.ptp([s.yaw for s in observer]) > np.deg2rad(20)  # the observer turns: backgrounds vary


def test_plan_keeps_the_target_in_view_covers_the_image_and_keeps_apart(plan):
    times, target, observer = sample(plan, dt=0.1)
    uv, distances, in_view = [], [], []
    for t, tgt, obs in zip(times, target, observer, strict=True):
        p_cam = plan.camera_pose(t).inverse().apply(tgt.position)
        projected = CAL.project(p_cam[None])
        in_view.append(bool(CAL.contains(projected)[0]))
        uv.append(projected[0])
        distances.append(np.linalg.norm(p_cam))
        assert np.linalg.norm(tgt.position - obs.position) >= plan.config.min_separation_m - 0.02
    assert np.mean(in_view) > 0.95
    uv = np.array(uv)[in_view]
    occupancy, _, _ = np.histogram2d(uv[:, 1], uv[:, 0], bins=4, range=[[0, 320], [0, 320]])
    assert (occupancy > 0).all()  # every quarter-by-quarter cell of the image sees the target
    assert min(distances) < 0.5 and max(distances) > 1.6


def test_same_seed_same_plan():
    a = FlightPlan(PlanConfig(duration_s=20.0, **FENCE), CAL, camera_extrinsics(), np.random.default_rng(9))
    b = FlightPlan(PlanConfig(duration_s=20.0, **FENCE), CAL, camera_extrinsics(), np.random.default_rng(9))
    for t in (0.0, 3.3, 12.0):
        np.testing.assert_array_equal(a.target_setpoint(t).position, b.target_setpoint(t).position)


def test_bad_plan_configs():
    with pytest.raises(ConfigError, match="too small"):
        PlanConfig(duration_s=10, geofence_min=(0, 0, 0), geofence_max=(0.5, 0.5, 0.5))
    with pytest.raises(ConfigError, match="duration"):
        PlanConfig(duration_s=0, **FENCE)


def test_led_schedules_are_firmware_bitmasks():
    rng = np.random.default_rng(0)
    toggle = make_schedule("toggle", 30.0, rng)
    masks = [m for _, m in toggle.events]
    assert set(masks) == {ALL_ON, ALL_OFF} and all(a != b for a, b in itertools.pairwise(masks))
    gaps = np.diff([t for t, _ in toggle.events])
    assert gaps.min() >= 1.0 and gaps.max() <= 4.0
    assert make_schedule("on", 5.0, rng).bitmask_at(3.0) == ALL_ON
    assert make_schedule("off", 5.0, rng).bitmask_at(3.0) == ALL_OFF
    independent = make_schedule("independent", 30.0, rng)
    states = [led_states(m) for _, m in independent.events]
    assert all(m & 0x80 for _, m in independent.events)
    changes = [sum(a != b for a, b in zip(s0, s1, strict=True)) for s0, s1 in itertools.pairwise(states)]
    assert all(c == 1 for c in changes)  # one LED switches at a time
    assert len({s for s in states}) > 4  # mixed states appear
    assert toggle.bitmask_at(toggle.events[1][0] + 1e-6) == toggle.events[1][1]
    with pytest.raises(ConfigError, match="unknown LED mode"):
        make_schedule("disco", 5.0, rng)
