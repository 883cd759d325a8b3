"""The coordinate frames cfkit uses, defined once.

- `world`: the motion-capture frame, metres, z up (gravity along -z). Poses on `/mocap/*/pose` are in it.
- `body` (one per drone, `observer` and `target`): Crazyflie convention, origin at the motion-capture
  rigid-body origin (the drone's centre), x forward, y left, z up.
- `observer/camera`: the AI-deck camera in OpenCV optical convention, x right, y down, z forward along the
  optical axis, origin at the lens centre. Its pose in the observer body frame is the camera extrinsics
  `T_body_camera` (recorded on `/tf` and in the `cfkit.sequence` metadata).

Image coordinates `(u, v)` are pixels with the origin at the centre of the top-left pixel, u to the right,
v down, as OpenCV uses them.
"""

from __future__ import annotations

import numpy as np

from cfkit.geometry.transforms import Transform, quat_from_euler, quat_to_matrix

WORLD = "world"
OBSERVER = "observer"
TARGET = "target"
OBSERVER_CAMERA = "observer/camera"

# Columns are the optical axes (x right, y down, z forward) expressed in the body frame (x fwd, y left, z up).
R_BODY_OPTICAL = np.array(
    [
        [0.0, 0.0, 1.0],
        [-1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0],
    ]
)

# AI-deck 1.1 on a Crazyflie 2.1: the lens sits about 25 mm ahead of the body centre and slightly below it.
DEFAULT_CAMERA_FORWARD_M = 0.025
DEFAULT_CAMERA_UP_M = -0.005


def camera_extrinsics(
    forward_m: float = DEFAULT_CAMERA_FORWARD_M,
    left_m: float = 0.0,
    up_m: float = DEFAULT_CAMERA_UP_M,
    pitch_down_deg: float = 0.0,
) -> Transform:
    """`T_body_camera` of a forward-looking camera mounted on a Crazyflie.

    Args:
        forward_m: lens position along body x, metres.
        left_m: lens position along body y, metres.
        up_m: lens position along body z, metres.
        pitch_down_deg: tilt of the optical axis below the body's x axis, degrees.

    Returns:
        The transform mapping camera (optical) coordinates to body coordinates.
    """
    tilt = quat_to_matrix(quat_from_euler(0.0, np.deg2rad(pitch_down_deg), 0.0))
    return Transform(tilt @ R_BODY_OPTICAL, [forward_m, left_m, up_m])
