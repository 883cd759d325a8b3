"""Camera calibration, projection with lens distortion, and the label point.

Projection goes through OpenCV (`cv2.projectPoints`, `cv2.undistortPoints`) with the plumb-bob model
`(k1, k2, p1, p2, k3)`, so cfkit, OpenCV and every tool reading the recorded `foxglove.CameraCalibration`
agree on where a 3D point lands.
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
import yaml

from cfkit.errors import ConfigError, InputError
from cfkit.files import read_json, read_yaml
from cfkit.geometry.transforms import Transform

# Iterate the undistortion to convergence: OpenCV's default of five iterations leaves visible errors
# towards the corners of a wide lens.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)

# AI-deck HM01B0 with its stock lens at 320x320 (calibration used by the public nano2nano data).
AIDECK_FX = 184.0
AIDECK_DIST = (-0.096, 0.021, 0.0, 0.0, 0.0)


MAX_IMAGE_SIDE = 1 << 14  # px: no camera cfkit reads comes near; a larger size in a file is corrupt


def _whole(value: object, key: str) -> int:
    """A calibration file's image size entry as an int (a float with a fraction is not a size)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or value != int(value):
        raise ValueError(f"{key} is not a whole number of px: {value!r:.40}")
    return int(value)


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole intrinsics plus plumb-bob distortion for images of `width` x `height` pixels.

    Attributes:
        width: image width, px.
        height: image height, px.
        fx: focal length along u, px.
        fy: focal length along v, px.
        cx: principal point u, px (0 = centre of the first column).
        cy: principal point v, px.
        dist: distortion `(k1, k2, p1, p2, k3)`, dimensionless.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        try:
            dist = tuple(float(d) for d in self.dist)
        except (TypeError, ValueError, OverflowError):
            raise ConfigError(f"camera distortion must be numbers (k1, k2, p1, p2, k3), got {self.dist!r:.60}"
                              ) from None
        if len(dist) < 5:
            dist = dist + (0.0,) * (5 - len(dist))
        if len(dist) != 5:
            raise ConfigError(f"camera distortion needs 5 coefficients (k1, k2, p1, p2, k3), got {len(dist)}")
        object.__setattr__(self, "dist", dist)
        if not all(math.isfinite(v) for v in (self.fx, self.fy, self.cx, self.cy, *dist)):
            raise ConfigError(f"camera calibration values must be finite, got fx={self.fx}, fy={self.fy}, "
                              f"cx={self.cx}, cy={self.cy}, dist={dist}")
        if not (0 < self.width <= MAX_IMAGE_SIDE and 0 < self.height <= MAX_IMAGE_SIDE) or self.fx <= 0 or self.fy <= 0:
            raise ConfigError(
                f"camera calibration needs a size of 1 to {MAX_IMAGE_SIDE} px and positive focal lengths, got "
                f"{self.width}x{self.height}, fx={self.fx}, fy={self.fy}"
            )

    @classmethod
    def aideck(cls, size: int = 320) -> CameraCalibration:
        """The AI-deck's default calibration, scaled to `size` x `size` pixels."""
        base = cls(320, 320, AIDECK_FX, AIDECK_FX, 160.0, 160.0, AIDECK_DIST)
        return base if size == 320 else base.scaled(size, size)

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """Distortion coefficients as OpenCV wants them."""
        return np.array(self.dist, dtype=float)

    def scaled(self, width: int, height: int) -> CameraCalibration:
        """The same lens on an image resampled to `width` x `height` (distortion is resolution-free).

        Pixel centres map as `u' = (u + 0.5) * sx - 0.5`, which is what `cv2.resize` does.
        """
        sx = width / self.width
        sy = height / self.height
        return replace(
            self,
            width=int(width),
            height=int(height),
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates `(N, 2)` of points `(N, 3)` in the camera (optical) frame.

        Points behind the camera get NaN: the distortion polynomial has no meaning there.
        """
        points_cam = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        uv = np.full((len(points_cam), 2), np.nan)
        front = points_cam[:, 2] > 1e-9
        if np.any(front):
            projected, _ = cv2.projectPoints(
                points_cam[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist_coeffs
            )
            uv[front] = projected.reshape(-1, 2)
        return uv

    def unproject(self, uv: np.ndarray, depth: np.ndarray | float | None = None) -> np.ndarray:
        """Camera-frame rays `(N, 3)` with z = 1 through pixels `(N, 2)`, or points at z-depth `depth` (m)."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 1, 2)
        normalized = cv2.undistortPoints(uv, self.K, self.dist_coeffs, criteria=_UNDISTORT_CRITERIA)
        rays = np.concatenate([normalized.reshape(-1, 2), np.ones((len(uv), 1))], axis=1)
        if depth is None:
            return rays
        return rays * np.asarray(depth, dtype=float).reshape(-1, 1)

    def contains(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Whether pixel coordinates lie inside the image, at least `margin_px` from its border."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return (
                (uv[:, 0] >= -0.5 + margin_px)
                & (uv[:, 0] <= self.width - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px)
                & (uv[:, 1] <= self.height - 0.5 - margin_px)
            )

    @cached_property
    def pixel_rays(self) -> np.ndarray:
        """Undistorted camera-frame rays (z = 1) through every pixel centre, shape `(height, width, 2)`."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        rays = self.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
        return rays[:, :2].reshape(self.height, self.width, 2)

    def to_dict(self) -> dict:
        """Plain dict, as stored in calibration files and recording metadata."""
        data = asdict(self)
        data["dist"] = list(self.dist)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> CameraCalibration:
        """Inverse of `to_dict`; also accepts OpenCV-style `K` (3x3 or 9 values) and `D` keys."""
        data = dict(data)
        if "K" in data:
            try:
                k = np.asarray(data.pop("K"), dtype=float).reshape(3, 3)
            except (TypeError, ValueError, OverflowError):
                raise ConfigError("camera matrix K must be 3x3 numbers (or 9 in a row)") from None
            data.update(fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2])
        if "D" in data:
            data["dist"] = data.pop("D")
        known = {"width", "height", "fx", "fy", "cx", "cy", "dist"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown camera calibration keys {unknown}; expected {sorted(known)}")
        missing = sorted({"width", "height", "fx", "fy", "cx", "cy"} - set(data))
        if missing:
            raise ConfigError(f"camera calibration lacks {missing}")
        try:
            width, height = (_whole(data[key], key) for key in ("width", "height"))
            fx, fy, cx, cy = (float(data[key]) for key in ("fx", "fy", "cx", "cy"))
            dist = tuple(data.get("dist", (0.0,) * 5))
        except (TypeError, ValueError, OverflowError) as exc:
            raise ConfigError(f"camera calibration values must be numbers ({exc})") from None
        return cls(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy, dist=dist)

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        """Read a calibration from a YAML or JSON file (keys of `to_dict`, or `K` and `D`)."""
        path = Path(path)
        data = read_json(path, "calibration") if path.suffix == ".json" else read_yaml(path, "calibration")
        if not isinstance(data, dict):
            raise InputError(path, "calibration file must hold a mapping of keys to values")
        try:
            return cls.from_dict(data)
        except ConfigError as exc:
            raise InputError(path, str(exc)) from exc

    def save(self, path: str | Path) -> None:
        """Write the calibration as YAML (or JSON when the suffix is `.json`)."""
        path = Path(path)
        data = self.to_dict()
        path.write_text(json.dumps(data, indent=2) if path.suffix == ".json" else yaml.safe_dump(data))


def target_image_point(
    calibration: CameraCalibration,
    T_world_camera: Transform,
    target_position_world: np.ndarray,
    min_distance_m: float = 0.1,
    max_distance_m: float = 4.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The label point: the target's body origin projected into the observer image.

    Args:
        calibration: the observer camera's calibration.
        T_world_camera: the camera pose in the world.
        target_position_world: target body origins `(N, 3)` (or `(3,)`) in the world, metres.
        min_distance_m: closer than this the target does not count as visible.
        max_distance_m: further than this the target does not count as visible.

    Returns:
        `(uv, visible, distance_m)`: pixel coordinates `(N, 2)` (NaN behind the camera), whether the origin
        is in front of the camera, inside the image and within the distance range, and the distance from the
        lens to the target origin.
    """
    p_cam = T_world_camera.inverse().apply(np.asarray(target_position_world, dtype=float).reshape(-1, 3))
    uv = calibration.project(p_cam)
    distance = np.linalg.norm(p_cam, axis=1)
    visible = (
        (p_cam[:, 2] > 0)
        & calibration.contains(uv)
        & (distance >= min_distance_m)
        & (distance <= max_distance_m)
    )
    return uv, visible, distance
