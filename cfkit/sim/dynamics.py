"""A Crazyflie's translational dynamics as its position controller makes them look from outside.

Not a rotor model: a second-order tracker of position (or velocity) setpoints with the lag, speed and
acceleration limits of a Crazyflie 2.1 under the stock PID controller, whose attitude follows from the
acceleration it produces (thrust along body z, so a drone that accelerates tilts), plus hover wobble:
slowly varying position and attitude disturbances like the ones air flow and estimator noise cause.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cfkit.angles import wrap_angle
from cfkit.geometry.transforms import (
    Transform,
    matrix_to_quat,
    quat_from_euler,
    quat_multiply,
    quat_to_matrix,
)

GRAVITY_M_S2 = 9.81
_WOBBLE_SMOOTHING_S = 0.1


@dataclass(frozen=True)
class DynamicsParams:
    """Limits and gains of the simulated position control loop.

    Attributes:
        max_speed_m_s: speed limit, m/s.
        max_accel_m_s2: acceleration limit, m/s^2 (a Crazyflie tilts about 17 degrees at 3 m/s^2).
        natural_freq_rad_s: bandwidth of the position loop, rad/s.
        damping: damping ratio of the position loop.
        accel_lag_s: first-order lag between commanded and achieved acceleration, s.
        max_yaw_rate_rad_s: yaw rate limit, rad/s.
        yaw_time_constant_s: time constant of yaw tracking, s.
        wobble_position_m: standard deviation of the hover wobble in position, m.
        wobble_attitude_rad: standard deviation of the hover wobble in roll and pitch, rad.
        wobble_time_constant_s: correlation time of the wobble, s.
    """

    max_speed_m_s: float = 1.0
    max_accel_m_s2: float = 3.0
    natural_freq_rad_s: float = 4.0
    damping: float = 0.9
    accel_lag_s: float = 0.08
    max_yaw_rate_rad_s: float = np.deg2rad(120.0)
    yaw_time_constant_s: float = 0.3
    wobble_position_m: float = 0.01
    wobble_attitude_rad: float = np.deg2rad(1.5)
    wobble_time_constant_s: float = 0.6


@dataclass
class DroneState:
    """Kinematic state of a simulated drone in the world frame.

    Attributes:
        position: body origin, m.
        velocity: m/s.
        acceleration: achieved acceleration (without gravity), m/s^2.
        yaw: heading about world z, rad.
        yaw_rate: rad/s.
        flying: motors running; a landed or stopped drone stays put on the floor.
    """

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    yaw_rate: float = 0.0
    flying: bool = True


class DroneDynamics:
    """One simulated drone, stepped in fixed time increments.

    Setpoints follow the Crazyflie commander: either a position (with optional velocity feed-forward) or a
    velocity, plus a yaw. The drone tracks the latest setpoint until a new one arrives.
    """

    def __init__(
        self,
        position: np.ndarray,
        yaw: float = 0.0,
        params: DynamicsParams | None = None,
        rng: np.random.Generator | None = None,
        flying: bool = True,
    ):
        self.params = params or DynamicsParams()
        self.state = DroneState(position=np.array(position, dtype=float), yaw=float(yaw), flying=flying)
        self._rng = rng or np.random.default_rng(0)
        # Wobble: an Ornstein-Uhlenbeck process (the *_drive states) smoothed by a 0.1 s low-pass, so poses
        # are smooth at motion-capture time scales, as a real airframe's inertia makes them.
        self._drive_position = np.zeros(3)
        self._drive_attitude = np.zeros(2)
        self._wobble_position = np.zeros(3)
        self._wobble_attitude = np.zeros(2)
        self._target_position = self.state.position.copy()
        self._target_velocity: np.ndarray | None = None
        self._velocity_mode = False
        self._target_yaw = self.state.yaw

    def set_position_setpoint(
        self, position: np.ndarray, yaw: float | None = None, velocity: np.ndarray | None = None
    ) -> None:
        """Track `position` (m, world) with optional feed-forward `velocity` (m/s) and `yaw` (rad)."""
        self._target_position = np.array(position, dtype=float)
        self._target_velocity = None if velocity is None else np.array(velocity, dtype=float)
        self._velocity_mode = False
        if yaw is not None:
            self._target_yaw = float(yaw)

    def set_velocity_setpoint(self, velocity: np.ndarray, yaw: float | None = None) -> None:
        """Track a world-frame `velocity` (m/s) and `yaw` (rad)."""
        self._target_velocity = np.array(velocity, dtype=float)
        self._velocity_mode = True
        if yaw is not None:
            self._target_yaw = float(yaw)

    def step(self, dt: float) -> None:
        """Advance the drone by `dt` seconds."""
        p = self.params
        s = self.state
        if not s.flying:
            s.velocity[:] = 0.0
            s.acceleration[:] = 0.0
            s.yaw_rate = 0.0
            return
        wn, zeta = p.natural_freq_rad_s, p.damping
        if self._velocity_mode:
            assert self._target_velocity is not None
            command = 2 * zeta * wn * (self._target_velocity - s.velocity)
        else:
            feed_forward = self._target_velocity if self._target_velocity is not None else np.zeros(3)
            command = wn * wn * (self._target_position - s.position) + 2 * zeta * wn * (feed_forward - s.velocity)
        norm = np.linalg.norm(command)
        if norm > p.max_accel_m_s2:
            command *= p.max_accel_m_s2 / norm
        blend = min(1.0, dt / p.accel_lag_s)
        s.acceleration += blend * (command - s.acceleration)
        s.velocity += s.acceleration * dt
        speed = np.linalg.norm(s.velocity)
        if speed > p.max_speed_m_s:
            s.velocity *= p.max_speed_m_s / speed
        s.position += s.velocity * dt

        yaw_error = wrap_angle(self._target_yaw - s.yaw)
        s.yaw_rate = float(np.clip(yaw_error / p.yaw_time_constant_s, -p.max_yaw_rate_rad_s, p.max_yaw_rate_rad_s))
        s.yaw = wrap_angle(s.yaw + s.yaw_rate * dt)

        # Ornstein-Uhlenbeck wobble: exact discretisation keeps its variance independent of dt.
        decay = np.exp(-dt / p.wobble_time_constant_s)
        spread = np.sqrt(1 - decay * decay)
        kick_position = spread * p.wobble_position_m * self._rng.standard_normal(3)
        kick_attitude = spread * p.wobble_attitude_rad * self._rng.standard_normal(2)
        self._drive_position = decay * self._drive_position + kick_position
        self._drive_attitude = decay * self._drive_attitude + kick_attitude
        smooth = min(1.0, dt / _WOBBLE_SMOOTHING_S)
        self._wobble_position += smooth * (self._drive_position - self._wobble_position)
        self._wobble_attitude += smooth * (self._drive_attitude - self._wobble_attitude)

    def land_now(self) -> None:
        """Cut the motors and put the drone on the floor below it (emergency stop or a completed landing)."""
        self.state.flying = False
        self.state.position[2] = 0.0
        self.state.velocity[:] = 0.0
        self.state.acceleration[:] = 0.0

    def start(self) -> None:
        """Spin the motors up: the drone tracks setpoints again (from where it is)."""
        if not self.state.flying:
            self.state.flying = True
            self._target_position = self.state.position.copy()
            self._target_velocity = None
            self._velocity_mode = False

    @property
    def quaternion(self) -> np.ndarray:
        """Attitude `(x, y, z, w)`: thrust axis along acceleration + gravity, heading `yaw`, plus wobble."""
        s = self.state
        ax, ay, az = (float(a) for a in s.acceleration)
        tz = az + GRAVITY_M_S2
        norm = math.sqrt(ax * ax + ay * ay + tz * tz)
        zx, zy, zz = ax / norm, ay / norm, tz / norm  # thrust axis = body z
        hx, hy = math.cos(s.yaw), math.sin(s.yaw)  # heading
        yx, yy, yz = zy * 0.0 - zz * hy, zz * hx - zx * 0.0, zx * hy - zy * hx  # y = z x heading
        norm = math.sqrt(yx * yx + yy * yy + yz * yz)
        yx, yy, yz = yx / norm, yy / norm, yz / norm
        xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # x = y x z
        q = matrix_to_quat(np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]]))
        if s.flying:
            q = quat_multiply(q, quat_from_euler(self._wobble_attitude[0], self._wobble_attitude[1], 0.0))
        return q

    @property
    def position(self) -> np.ndarray:
        """Body origin in the world including hover wobble, m."""
        if not self.state.flying:
            return self.state.position.copy()
        return self.state.position + self._wobble_position

    @property
    def pose(self) -> Transform:
        """`T_world_body`."""
        return Transform(quat_to_matrix(self.quaternion), self.position)

    @property
    def angular_velocity_world(self) -> np.ndarray:
        """Approximate body angular velocity in the world frame (yaw rate only; tilt changes are slow), rad/s."""
        return np.array([0.0, 0.0, self.state.yaw_rate])
