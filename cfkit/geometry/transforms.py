"""Rigid transforms and unit quaternions, pure numpy.

Quaternions are `(x, y, z, w)` arrays (Hamilton convention), the order Foxglove, Rerun and scipy use;
motion-capture libraries that expose `w, x, y, z` are converted at the port. Functions accept arrays
of shape `(..., 4)` so that whole recordings are processed at once.

A `Transform` named `T_a_b` maps coordinates in frame `b` to frame `a`: `p_a = T_a_b.apply(p_b)`, and
`T_a_c = T_a_b @ T_b_c`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


def _stack_last(parts: list) -> np.ndarray:
    """`np.stack(parts, axis=-1)`, with a fast path for scalars (one quaternion at a time is the common case)."""
    if all(np.ndim(p) == 0 for p in parts):
        return np.array([float(p) for p in parts])
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Scale quaternions to unit length."""
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        return q / math.sqrt(float(q @ q))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse rotation of unit quaternions."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product `a * b` (rotation `b` first, then `a`)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return _stack_last(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices `(..., 3, 3)` of unit quaternions `(..., 4)`."""
    q = quat_normalize(q)
    if q.ndim == 1:  # the common single-pose case, ten times faster than the broadcasting form
        x, y, z, w = (float(c) for c in q)
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions `(..., 4)` with `w >= 0` of rotation matrices `(..., 3, 3)`."""
    R = np.asarray(R, dtype=float)
    if R.ndim == 2:
        return _matrix_to_quat_single(R)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Build all four candidates and keep the numerically best one (largest diagonal term).
    candidates = np.stack(
        [
            np.stack([1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0],
                      R[..., 2, 1] - R[..., 1, 2]], axis=-1),
            np.stack([R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1],
                      R[..., 0, 2] - R[..., 2, 0]], axis=-1),
            np.stack([R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22,
                      R[..., 1, 0] - R[..., 0, 1]], axis=-1),
            np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1],
                      1 + m00 + m11 + m22], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(np.stack([m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11, m00 + m11 + m22], -1), -1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = quat_normalize(q)
    return np.where(q[..., 3:] < 0, -q, q)


def _matrix_to_quat_single(R: np.ndarray) -> np.ndarray:
    """Shepperd's method for one matrix, in plain floats."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    trace = m00 + m11 + m22
    if trace >= max(m00, m11, m22):
        s = math.sqrt(1.0 + trace) * 2
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, s / 4)
    elif m00 >= m11 and m00 >= m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        q = (s / 4, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 >= m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        q = ((m01 + m10) / s, s / 4, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2
        q = ((m02 + m20) / s, (m12 + m21) / s, s / 4, (m10 - m01) / s)
    out = np.array(q)
    out /= math.sqrt(float(out @ out))
    return -out if out[3] < 0 else out


def quat_from_euler(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternions from roll, pitch, yaw in radians (rotation about z, then y, then x: R = Rz Ry Rx)."""
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return _stack_last(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
    )


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw in radians `(..., 3)` of quaternions (inverse of `quat_from_euler`)."""
    x, y, z, w = np.moveaxis(quat_normalize(q), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions, `alpha` in [0, 1], along the short arc."""
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    alpha = np.asarray(alpha, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    # Nearly identical rotations: linear interpolation is exact to float precision and avoids 0/0.
    near = sin_theta < 1e-6
    safe = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1 - alpha, np.sin((1 - alpha) * theta) / safe)
    w1 = np.where(near, alpha, np.sin(alpha * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def rotation_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, in [0, pi], of unit quaternions."""
    w = np.abs(quat_normalize(q)[..., 3])
    return 2 * np.arccos(np.clip(w, -1.0, 1.0))


@dataclass(frozen=True)
class Transform:
    """A rigid transform `T_a_b` (rotation then translation) mapping frame `b` coordinates into frame `a`.

    Attributes:
        rotation: 3x3 rotation matrix, columns are `b`'s axes expressed in `a`.
        translation: origin of `b` expressed in `a`, metres.
    """

    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=float).reshape(3, 3))
        object.__setattr__(self, "translation", np.asarray(self.translation, dtype=float).reshape(3))

    @classmethod
    def identity(cls) -> Transform:
        """The identity transform."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_pose(cls, position: np.ndarray, quaternion: np.ndarray) -> Transform:
        """Transform from a position (m) and an `(x, y, z, w)` quaternion."""
        return cls(quat_to_matrix(np.asarray(quaternion, dtype=float)), position)

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> Transform:
        """Transform from a 4x4 homogeneous matrix."""
        matrix = np.asarray(matrix, dtype=float)
        return cls(matrix[:3, :3], matrix[:3, 3])

    @property
    def quaternion(self) -> np.ndarray:
        """Rotation as an `(x, y, z, w)` unit quaternion with `w >= 0`."""
        return matrix_to_quat(self.rotation)

    def as_matrix(self) -> np.ndarray:
        """4x4 homogeneous matrix."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation
        matrix[:3, 3] = self.translation
        return matrix

    def inverse(self) -> Transform:
        """`T_b_a` from `T_a_b`."""
        rotation_t = self.rotation.T
        return Transform(rotation_t, -rotation_t @ self.translation)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points `(..., 3)` from frame `b` into frame `a`."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def apply_vector(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate direction vectors `(..., 3)` from frame `b` into frame `a` (no translation)."""
        return np.asarray(vectors, dtype=float) @ self.rotation.T

    def __matmul__(self, other: Transform) -> Transform:
        return Transform(self.rotation @ other.rotation, self.rotation @ other.translation + self.translation)
