"""The servo loop's response to a step of the target, in virtual time: the observer's simulated dynamics, its
camera seeing the target through cfkit.geometry (its tilt under acceleration included), the controller with
fly-track's gains (Python twin and the C core) and a frame latency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cfkit.deploy.ccore import ServoCore
from cfkit.deploy.onboard_cores import servo_library
from cfkit.geometry.camera import CameraCalibration, target_image_point
from cfkit.geometry.frames import camera_extrinsics
from cfkit.sim.dynamics import DroneDynamics
from cfkit.track.config import TrackConfig
from cfkit.track.servo import Mode, ObserverState, Prediction, ServoController, SetpointKind
from cfkit.track.trajectories import CameraGeometry, TrackPlane, ideal_observer, target_start

DT = 0.01
FPS = 30.0
LATENCY_S = 0.03  # capture -> prediction at the controller
YAW = 0.4
DISTANCE = 0.8
TAU = 0.5
CALIBRATION = CameraCalibration.aideck()


def gains():
    config = TrackConfig(target="udp://a:1", observer="udp://a:2", camera="tcp://c", mocap="sim://m:1",
                         out="x.mcap", model="run", distance_m=DISTANCE, time_constant_s=TAU)
    c = CALIBRATION
    return config.servo_params(c.fx, c.fy, c.cx, c.cy)


class CCore:
    """The C core behind the Python twin's interface (milliseconds, dicts)."""

    def __init__(self, params):
        self.core = ServoCore(servo_library(), {
            "k_lateral": params.k_lateral_mps_per_px, "k_vertical": params.k_vertical_mps_per_px,
            "max_speed": params.max_speed_mps, "target_u": params.target_u_px, "target_v": params.target_v_px,
            "min_confidence": params.min_confidence, "hover_after_ms": round(params.hover_after_s * 1000),
            "land_after_ms": round(params.land_after_s * 1000)})

    @staticmethod
    def _state(s: ObserverState) -> dict:
        return {"time_ms": round(s.time_s * 1000), "x": s.x_m, "y": s.y_m, "z": s.z_m, "yaw": s.yaw_rad}

    def engage(self, state: ObserverState) -> None:
        self.core.engage(self._state(state))

    def update(self, state: ObserverState, prediction: Prediction | None = None):
        p = None if prediction is None else {"time_ms": round(prediction.time_s * 1000), "u": prediction.u_px,
                                             "v": prediction.v_px, "confidence": prediction.confidence,
                                             "led": 0.5, "frame_id": 0}
        sp = self.core.update(self._state(state), p)
        return _Setpoint(Mode(sp["mode"]), SetpointKind(sp["kind"]), sp["vx"], sp["vy"], sp["vz"], sp["x"], sp["y"],
                         sp["z"], sp["yaw"])


class _Setpoint:
    def __init__(self, mode, kind, vx, vy, vz, x, y, z, yaw):
        self.mode, self.kind = mode, kind
        self.vx_mps, self.vy_mps, self.vz_mps, self.x_m, self.y_m, self.z_m, self.yaw_rad = vx, vy, vz, x, y, z, yaw


def respond(controller, step_y: float, step_z: float, seconds: float = 5.0):
    """Fly the observer against a target that jumps by (step_y, step_z) on its plane at t = 0; plane coordinates
    of the observer minus the ideal, and the observer's yaw, over time."""
    geometry = CameraGeometry(CALIBRATION, camera_extrinsics(), (CALIBRATION.cx, CALIBRATION.cy))
    plane = TrackPlane([0.5, -0.3, 1.0], YAW)
    target = target_start(plane, geometry, DISTANCE) + step_y * plane.lateral + np.array([0.0, 0.0, step_z])
    ideal = plane.coords(ideal_observer(target, plane, geometry))
    drone = DroneDynamics(plane.origin, YAW, rng=np.random.default_rng(3))
    drone.params = drone.params.__class__(wobble_position_m=0.0, wobble_attitude_rad=0.0)

    def state(t: float) -> ObserverState:
        p = drone.state.position
        return ObserverState(t, float(p[0]), float(p[1]), float(p[2]), drone.state.yaw)

    def apply(sp) -> None:
        if sp.kind == SetpointKind.VELOCITY:
            drone.set_velocity_setpoint(np.array([sp.vx_mps, sp.vy_mps, sp.vz_mps]), yaw=sp.yaw_rad)
        elif sp.kind == SetpointKind.POSITION:
            drone.set_position_setpoint(np.array([sp.x_m, sp.y_m, sp.z_m]), yaw=sp.yaw_rad)

    controller.engage(state(0.0))
    pending: list[Prediction] = []
    errors, yaws, times = [], [], []
    next_frame, next_tick = 0.0, 0.0
    for i in range(round(seconds / DT)):
        t = i * DT
        if t + 1e-9 >= next_frame:  # a frame: the camera as it is posed now (tilted when accelerating)
            next_frame += 1.0 / FPS
            uv, visible, _ = target_image_point(CALIBRATION, drone.pose @ camera_extrinsics(), target)
            assert visible[0], "the target left the image"
            pending.append(Prediction(t + LATENCY_S, float(uv[0, 0]), float(uv[0, 1]), 0.9))
        while pending and pending[0].time_s <= t + 1e-9:
            apply(controller.update(state(t), pending.pop(0)))
        if t + 1e-9 >= next_tick:  # the 20 Hz timer update between frames
            next_tick += 0.05
            apply(controller.update(state(t)))
        drone.step(DT)
        times.append(t + DT)
        errors.append(plane.coords(drone.state.position) - ideal)
        yaws.append(drone.state.yaw)
    return np.array(times), np.array(errors), np.array(yaws)


@pytest.mark.parametrize("make", [ServoController, CCore], ids=["python", "c"])
@pytest.mark.parametrize(("step_y", "step_z"), [(0.2, 0.0), (0.0, -0.15), (-0.15, 0.1)])
def test_the_observer_settles_on_the_ideal_position_after_a_step(make, step_y, step_z):
    times, errors, yaws = respond(make(gains()), step_y, step_z)
    step = np.array([step_y, step_z])
    size = float(np.linalg.norm(step))
    error = np.linalg.norm(errors, axis=1)
    assert error[0] == pytest.approx(size, abs=0.01)
    # First order with the configured time constant, slowed a little by the drone's own velocity lag and the
    # frame latency: 63 % of the way after about tau, settled within 2 cm after 5 tau, no overshoot to speak of.
    rise = times[np.argmax(error <= size * math.exp(-1))]
    assert 0.8 * TAU <= rise <= 1.6 * TAU
    assert error[times >= 5 * TAU].max() < 0.02
    along = -(errors @ step) / size  # the way still to go: starts at +size, must not swing far past zero
    assert along.min() > -0.05 * size
    assert np.abs(yaws - YAW).max() < math.radians(1.0)  # constant yaw


def test_the_python_twin_and_the_c_core_fly_the_same_response():
    _, python, _ = respond(ServoController(gains()), 0.2, -0.1)
    _, c, _ = respond(CCore(gains()), 0.2, -0.1)
    assert np.abs(python - c).max() < 0.002  # float32 in C, float64 in Python
