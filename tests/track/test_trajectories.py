"""The tracking experiment's geometry: the observer's plane, the ideal observer position, the trajectories and
their placement in the room."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.errors import ConfigError
from cfkit.geometry.camera import CameraCalibration, target_image_point
from cfkit.geometry.frames import camera_extrinsics
from cfkit.geometry.transforms import Transform
from cfkit.track.plan import plan_track
from cfkit.track.trajectories import (
    TRAJECTORIES,
    CameraGeometry,
    TrackPlane,
    ideal_observer,
    make_trajectory,
    target_start,
)

AIDECK = CameraCalibration.aideck()


def camera(pitch_down_deg: float = 0.0, target_px=(160.0, 160.0)) -> CameraGeometry:
    return CameraGeometry(AIDECK, camera_extrinsics(pitch_down_deg=pitch_down_deg), target_px)


def image_point(observer: np.ndarray, yaw: float, geometry: CameraGeometry, target: np.ndarray) -> np.ndarray:
    """Where a level observer at `observer` with `yaw` sees `target`, through cfkit.geometry (independently of the
    module under test)."""
    plane = TrackPlane(observer, yaw)
    T_world_camera = Transform(plane.rotation, observer) @ geometry.T_body_camera
    uv, _, _ = target_image_point(geometry.calibration, T_world_camera, target)
    return uv[0]


def test_plane_axes_and_coordinates():
    plane = TrackPlane([1.0, 2.0, 1.0], math.pi / 2)  # looking along +y: the lateral axis (body +y) is -x
    assert np.allclose(plane.heading, [0, 1, 0], atol=1e-12) and np.allclose(plane.lateral, [-1, 0, 0], atol=1e-12)
    point = np.array([0.5, 2.7, 1.3])
    y, z = plane.coords(point)
    assert (y, z) == pytest.approx((0.5, 1.3)) and plane.off_plane(point) == pytest.approx(0.7)
    assert np.allclose(plane.coords(plane.point(y, z)), [y, z])


@settings(max_examples=60, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), pitch=st.floats(-15, 15), du=st.floats(-60, 60), dv=st.floats(-60, 60),
       offset=st.tuples(st.floats(-0.6, 0.6), st.floats(0.4, 2.0), st.floats(-0.4, 0.4)))
def test_from_the_ideal_position_the_target_is_on_the_servo_pixel(yaw, pitch, du, dv, offset):
    geometry = camera(pitch, (160.0 + du, 160.0 + dv))
    plane = TrackPlane([0.3, -0.2, 1.0], yaw)
    lateral, along, up = offset
    target = plane.origin + lateral * plane.lateral + along * plane.heading + np.array([0.0, 0.0, up])
    ideal = ideal_observer(target, plane, geometry)
    assert abs(plane.off_plane(ideal)) < 1e-9  # on the observer's plane
    assert np.allclose(image_point(ideal, yaw, geometry, target), geometry.target_px, atol=1e-3)


def test_for_the_aideck_the_ideal_is_the_target_projected_onto_the_plane_up_to_the_lens_offset():
    plane = TrackPlane([0.0, 0.0, 1.0], 0.3)
    target = plane.origin + 0.25 * plane.lateral + 0.9 * plane.heading + np.array([0.0, 0.0, 0.1])
    ideal = ideal_observer(target, plane, camera())
    lens = camera_extrinsics().translation  # 2.5 cm forward, 0.5 cm down, no tilt
    assert np.allclose(plane.coords(ideal), plane.coords(target) - [lens[1], lens[2]], atol=1e-6)
    start = target_start(plane, camera(), 0.8)
    assert np.allclose(image_point(plane.origin, 0.3, camera(), start), (160, 160), atol=1e-3)
    assert plane.off_plane(start) == pytest.approx(0.8 + lens[0])


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_trajectories_start_at_rest_and_stay_within_their_amplitudes(name):
    trajectory = make_trajectory(name, 30.0, 0.3, 0.2, period_s=10.0, step_s=3.0)
    offsets = trajectory.offsets(np.linspace(0, 30, 3001))
    assert np.allclose(offsets[0], 0.0)
    assert np.abs(offsets[:, 0]).max() <= 0.3 + 1e-12 and np.abs(offsets[:, 1]).max() <= 0.2 + 1e-12
    assert np.abs(offsets[:, 0]).max() > 0.29 and np.abs(offsets[:, 1]).max() > 0.19  # they do use the room
    if name != "steps":  # smooth: no jump between 10 ms samples
        assert np.abs(np.diff(offsets, axis=0)).max() < 0.004  # 0.4 m/s at most


def test_steps_hold_each_corner_for_the_step_time():
    steps = make_trajectory("steps", 24.0, 0.3, 0.2, step_s=4.0)
    assert [steps.offset(t) for t in (1, 5, 9, 13, 17, 21)] == [
        (0.0, 0.0), (0.3, 0.0), (0.3, 0.2), (-0.3, 0.2), (-0.3, -0.2), (0.0, 0.0)]


def test_unknown_trajectories_and_bad_lengths_are_refused():
    with pytest.raises(ConfigError, match="unknown trajectory 'zigzag'; choose from sweep, figure8, steps"):
        make_trajectory("zigzag", 10.0)
    with pytest.raises(ConfigError, match="positive"):
        make_trajectory("sweep", 0.0)


@pytest.mark.parametrize(("fence", "floor", "heading"), [
    ((-2.0, -1.0, 0.0, 2.0, 1.0, 2.0), {"observer": [-1.0, 0.0, 0.0], "target": [1.0, 0.0, 0.0]}, (1, 0)),
    ((-2.0, -1.0, 0.0, 2.0, 1.0, 2.0), {"observer": [1.0, 0.0, 0.0], "target": [-1.0, 0.0, 0.0]}, (-1, 0)),
    ((-1.0, -2.5, 0.0, 1.0, 2.5, 2.0), {"observer": [0.5, 0.5, 0.0], "target": [0.0, 1.5, 0.0]}, (0, 1)),
])
def test_the_plan_looks_along_the_long_side_and_keeps_both_drones_inside(fence, floor, heading):
    lo, hi, margin = np.array(fence[:3]), np.array(fence[3:]), 0.3
    plan = plan_track(lo, hi, {k: np.array(v) for k, v in floor.items()}, camera(), "figure8", 20.0,
                      distance_m=0.8, height_m=1.0, amplitude_y_m=2.0, amplitude_z_m=2.0, margin_m=margin)
    assert np.allclose(plan.plane.heading[:2], heading, atol=1e-9)
    assert abs(plan.plane.off_plane(plan.target_start) - 0.8 - camera_extrinsics().translation[0]) < 1e-9
    targets = np.array([plan.target_position(t) for t in np.linspace(0, 20, 401)])
    ideals = plan.ideal(targets)
    for points in (targets, ideals):
        assert np.all(points >= lo + margin - 1e-6) and np.all(points <= hi - margin + 1e-6)
    assert plan.trajectory.amplitude_y_m < 2.0 and plan.trajectory.amplitude_z_m < 2.0  # shrunk to fit
    assert np.allclose(plan.ideal(plan.target_start), plan.plane.origin, atol=1e-9)  # a perfect observer starts there
    # The target faces the observer.
    assert np.allclose([math.cos(plan.target_yaw_rad), math.sin(plan.target_yaw_rad)], -plan.plane.heading[:2])


def test_a_room_too_short_for_the_distance_is_refused():
    with pytest.raises(ConfigError, match="no room for a 2 m distance"):
        plan_track((-1, -1, 0), (1, 1, 2), {"observer": np.zeros(3), "target": np.ones(3)}, camera(), "sweep", 10.0,
                   distance_m=2.0)
