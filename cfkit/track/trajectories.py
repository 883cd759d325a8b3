"""The tracking experiment's geometry: the observer's plane, the target's scripted trajectories, and the ideal
observer trajectory (paper section V-E).

Frames (`cfkit.geometry.frames`): positions in the `world` frame, m; the observer flies at the constant yaw
`yaw_rad` it starts with, its camera looking along its body x axis (the AI-deck's mount). The observer moves on
its **plane**: the vertical plane through its start position orthogonal to its (horizontal) camera heading
`h = (cos yaw, sin yaw, 0)`. Points of that plane are given by two coordinates, as in the paper's Fig. 7:

- `y`: along the plane's lateral axis `l = (-sin yaw, cos yaw, 0)` (the observer's body +y, left), from the
  observer's start position;
- `z`: the world height.

The target flies its trajectory on a parallel plane at `distance_m` along `h`; at time 0 it is where the
observer's camera sees it on the servo's target pixel (the image centre), so a perfect observer starts where
it is. The **ideal observer position** for a target position `p` is the point `o` of the observer's plane
from which the camera sees `p` on that pixel, with the body level at the held yaw:

    lens(o) = o + R_yaw t_body_camera,   ray r = R_yaw R_body_camera unproject(target pixel)
    o + R_yaw t_body_camera + s r = p,   (o - start) . h = 0
    =>  s = ((p - start - R_yaw t_body_camera) . h) / (r . h),   o = p - R_yaw t_body_camera - s r

For the AI-deck (optical axis along body x, principal point as the target pixel) this is the paper's
definition, the target's position projected onto the observer's plane, up to the lens offset (2.5 cm forward,
0.5 cm down) which the formula accounts for.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cfkit.errors import ConfigError
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform, quat_from_euler, quat_to_matrix

TRAJECTORIES = ("sweep", "figure8", "steps")
RAMP_S = 1.0  # the sweep and the figure eight fade in over this long


@dataclass(frozen=True)
class TrackPlane:
    """The observer's plane of motion.

    Attributes:
        origin: the observer's start position (world, m).
        yaw_rad: the held yaw (world, rad).
    """

    origin: np.ndarray
    yaw_rad: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=float).reshape(3))
        object.__setattr__(self, "yaw_rad", float(self.yaw_rad))

    @property
    def heading(self) -> np.ndarray:
        """The camera's horizontal heading `h` (world, unit)."""
        return np.array([math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0])

    @property
    def lateral(self) -> np.ndarray:
        """The plane's lateral axis `l` (world, unit): the observer's body +y (left)."""
        return np.array([-math.sin(self.yaw_rad), math.cos(self.yaw_rad), 0.0])

    @property
    def rotation(self) -> np.ndarray:
        """`R_world_body` of the level observer at the held yaw."""
        return quat_to_matrix(quat_from_euler(0.0, 0.0, self.yaw_rad))

    @property
    def quaternion(self) -> np.ndarray:
        """The level observer's orientation `(x, y, z, w)`."""
        return quat_from_euler(0.0, 0.0, self.yaw_rad)

    def coords(self, points: np.ndarray) -> np.ndarray:
        """`(y, z)` plane coordinates `(..., 2)` of world points `(..., 3)`, m (`y` from the start position)."""
        p = np.asarray(points, dtype=float)
        return np.stack([(p - self.origin) @ self.lateral, p[..., 2]], axis=-1)

    def point(self, y: float | np.ndarray, z: float | np.ndarray) -> np.ndarray:
        """World points of plane coordinates (inverse of `coords`)."""
        y, z = np.asarray(y, dtype=float), np.asarray(z, dtype=float)
        p = self.origin + y[..., None] * self.lateral
        p = np.array(p, dtype=float)
        p[..., 2] = z
        return p

    def off_plane(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points from the plane along the heading, m."""
        return (np.asarray(points, dtype=float) - self.origin) @ self.heading


@dataclass(frozen=True)
class CameraGeometry:
    """What the ideal trajectory needs of the observer's camera.

    Attributes:
        calibration: intrinsics (the target pixel is unprojected through it, distortion included).
        T_body_camera: extrinsics.
        target_px: `(u, v)` the servo keeps the target on, px.
    """

    calibration: CameraCalibration
    T_body_camera: Transform
    target_px: tuple[float, float]

    def ray_body(self) -> np.ndarray:
        """The unit ray through the target pixel, in the body frame."""
        ray_cam = self.calibration.unproject(np.array([self.target_px], dtype=float))[0]
        ray = self.T_body_camera.apply_vector(ray_cam)
        return ray / np.linalg.norm(ray)


def ideal_observer(target_world: np.ndarray, plane: TrackPlane, camera: CameraGeometry) -> np.ndarray:
    """Ideal observer positions `(..., 3)` for target positions `(..., 3)` (world, m): see the module docstring.

    Raises:
        ValueError: the target pixel's ray is parallel to the plane (it never reaches the target's plane).
    """
    p = np.asarray(target_world, dtype=float)
    R = plane.rotation
    lens = R @ camera.T_body_camera.translation
    ray = R @ camera.ray_body()
    along = float(ray @ plane.heading)
    if along < 1e-6:
        raise ValueError("the servo's target pixel looks away from the heading: no ideal observer position")
    s = ((p - plane.origin - lens) @ plane.heading) / along
    return p - lens - s[..., None] * ray


def target_start(plane: TrackPlane, camera: CameraGeometry, distance_m: float) -> np.ndarray:
    """Where the target starts: seen on the target pixel from the plane's origin, `distance_m` along the heading
    from the lens."""
    R = plane.rotation
    lens = plane.origin + R @ camera.T_body_camera.translation
    ray = R @ camera.ray_body()
    return lens + (distance_m / float(ray @ plane.heading)) * ray


@dataclass(frozen=True)
class Trajectory:
    """A scripted target trajectory on its plane: offsets from its start position.

    Attributes:
        name: one of `TRAJECTORIES`.
        duration_s: length, s.
        amplitude_y_m: largest lateral offset, m.
        amplitude_z_m: largest vertical offset, m.
        offset: `t -> (dy, dz)` in m, with `offset(0) = (0, 0)`.
    """

    name: str
    duration_s: float
    amplitude_y_m: float
    amplitude_z_m: float
    offset: Callable[[float], tuple[float, float]]

    def offsets(self, times_s: np.ndarray) -> np.ndarray:
        """`(N, 2)` offsets at times (clamped to the trajectory's span)."""
        return np.array([self.offset(float(np.clip(t, 0.0, self.duration_s))) for t in np.atleast_1d(times_s)])


def _smoothstep(x: float) -> float:
    x = min(1.0, max(0.0, x))
    return x * x * (3.0 - 2.0 * x)


def make_trajectory(name: str, duration_s: float, amplitude_y_m: float = 0.3, amplitude_z_m: float = 0.2,
                    period_s: float = 16.0, step_s: float = 4.0) -> Trajectory:
    """One of the scripted trajectories.

    - `sweep`: the paper's kind of slow sweeps on the plane: lateral `A_y sin(2 pi t / T)` and vertical
      `A_z sin(2 pi t / (1.5 T))`, so that the two sweeps drift against each other and cover the plane;
    - `figure8`: a figure eight, `(A_y sin(2 pi t / T), A_z sin(4 pi t / T))`;
    - `steps`: hold, then jump to (+A_y, 0), (+A_y, +A_z), (-A_y, +A_z), (-A_y, -A_z), (0, 0), ... every
      `step_s` (the target's own position controller makes the move: a step for the observer's servo).

    The sweep and the figure eight fade in over their first `RAMP_S` seconds (smoothstep on the amplitude), so
    the target does not start with a jump in velocity.

    Args:
        name: one of `TRAJECTORIES`.
        duration_s: length, s.
        amplitude_y_m: lateral amplitude, m.
        amplitude_z_m: vertical amplitude, m.
        period_s: period of the sweep and the figure eight, s.
        step_s: hold time of each step, s.

    Raises:
        ConfigError: an unknown name or a non-positive length or period.
    """
    if name not in TRAJECTORIES:
        raise ConfigError(f"unknown trajectory {name!r}; choose from {', '.join(TRAJECTORIES)}")
    if not duration_s > 0 or not period_s > 0 or not step_s > 0:
        raise ConfigError("trajectory duration, period and step time must be positive")
    if amplitude_y_m < 0 or amplitude_z_m < 0:
        raise ConfigError("trajectory amplitudes must not be negative")
    a_y, a_z = float(amplitude_y_m), float(amplitude_z_m)
    w = 2.0 * math.pi / period_s
    if name == "sweep":
        def offset(t: float) -> tuple[float, float]:
            k = _smoothstep(t / RAMP_S)
            return k * a_y * math.sin(w * t), k * a_z * math.sin(w * t / 1.5)
    elif name == "figure8":
        def offset(t: float) -> tuple[float, float]:
            k = _smoothstep(t / RAMP_S)
            return k * a_y * math.sin(w * t), k * a_z * math.sin(2.0 * w * t)
    else:
        corners = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (0.0, 0.0))

        def offset(t: float) -> tuple[float, float]:
            i = int(t // step_s) % len(corners)
            return a_y * corners[i][0], a_z * corners[i][1]
    return Trajectory(name, float(duration_s), a_y, a_z, offset)
