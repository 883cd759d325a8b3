"""Frames, rigid transforms, camera models and projection (pure numpy and OpenCV)."""

from cfkit.geometry.camera import CameraCalibration, target_image_point
from cfkit.geometry.frames import camera_extrinsics
from cfkit.geometry.transforms import (
    Transform,
    matrix_to_quat,
    quat_from_euler,
    quat_multiply,
    quat_to_euler,
    quat_to_matrix,
    slerp,
)

__all__ = [
    "CameraCalibration",
    "Transform",
    "camera_extrinsics",
    "matrix_to_quat",
    "quat_from_euler",
    "quat_multiply",
    "quat_to_euler",
    "quat_to_matrix",
    "slerp",
    "target_image_point",
]
