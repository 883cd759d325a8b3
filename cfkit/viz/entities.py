"""Entity paths, timelines and the logging helpers that replay and the live viewer share.

Layout (3D in the motion-capture `world` frame, z up; 2D in image pixels of the recorded camera):

```
/world                                  ViewCoordinates (right-handed, z up)
/world/target, /world/observer          Transform3D per frame (motion-capture pose), axes; .../body a box
/world/observer/camera                  Transform3D (extrinsics from /tf) + Pinhole (recorded calibration)
/world/observer/camera/image            Image: the camera frame
/world/observer/camera/image/truth      Points2D: the true target point (empty when not in view)
/world/observer/camera/image/prediction Points2D: the model's point (with --model)
/world/observer/camera/image/position_map  SegmentationImage: the position map as a heat map (with --model)
/world/trajectory/target, .../observer  LineStrips3D: the whole flight (static)
/led/command                            Scalars: shared LED state commanded (1 on, 0 off, -1 mixed), a step series
/led/switch                             Scalars: one marker per switch
/led/label                              Scalars: the frame's LED label (-1 near a switch)
/led/probability                        Scalars: the model's LED-on probability (with --model)
/setpoint/target, /setpoint/observer    Scalars x, y, z: commanded positions, m
/error/target, /error/observer          Scalars: distance from the commanded position, m
/prediction/error_px                    Scalars: predicted to true point, px (with --model)
/log/commands                           TextLog: high-level commands (take-off, land, ...)
/info                                   TextDocument: the recording's metadata
```

Timelines: `capture_time` (the recording's own clock: capture time of frames, source time of poses and
commands, ns) and `frame` (index of the frame in the recording, frames only).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.viz import import_rerun

TIMELINE_TIME = "capture_time"
TIMELINE_FRAME = "frame"

WORLD = "/world"
CAMERA = f"{WORLD}/observer/camera"
IMAGE = f"{CAMERA}/image"
TRUTH = f"{IMAGE}/truth"
PREDICTION = f"{IMAGE}/prediction"
POSITION_MAP = f"{IMAGE}/position_map"
LED_COMMAND = "/led/command"
LED_SWITCH = "/led/switch"
LED_LABEL = "/led/label"
LED_PROBABILITY = "/led/probability"
PREDICTION_ERROR = "/prediction/error_px"
COMMANDS = "/log/commands"
INFO = "/info"
TELEMETRY = "/telemetry"

DRONES = ("target", "observer")
DRONE_COLORS = {"target": (255, 150, 0), "observer": (70, 130, 255)}
TRUTH_COLOR = (40, 230, 40)
PREDICTION_COLOR = (255, 40, 40)
# A Crazyflie 2.1: 92 mm motor to motor, about 30 mm tall with the AI-deck.
DRONE_HALF_SIZE_M = (0.046, 0.046, 0.015)
POINT_RADIUS_PX = 1.5
MARKER_HALF_SIZE = 0.035  # of the image width: the square drawn around a point


def body(name: str) -> str:
    """`/world/<name>`: a drone's motion-capture frame."""
    return f"{WORLD}/{name}"


def trajectory(name: str) -> str:
    """`/world/trajectory/<name>`."""
    return f"{WORLD}/trajectory/{name}"


def setpoint(drone: str) -> str:
    """`/setpoint/<drone>`."""
    return f"/setpoint/{drone}"


def tracking_error(drone: str) -> str:
    """`/error/<drone>`."""
    return f"/error/{drone}"


def telemetry(drone: str, figure: str) -> str:
    """`/telemetry/<drone>/<figure>`: a series of the drone's recorded telemetry (`link_quality`, `battery_v`, ...)."""
    return f"{TELEMETRY}/{drone}/{figure}"


def set_frame_time(rec, capture_ns: int, index: int | None = None) -> None:
    """Put the following rows at `capture_ns` on `capture_time` and, for frames, at `index` on `frame` (rows
    that are not frames get no `frame` time, rather than that of the last frame)."""
    rec.set_time(TIMELINE_TIME, timestamp=np.datetime64(int(capture_ns), "ns"))
    if index is not None:
        rec.set_time(TIMELINE_FRAME, sequence=int(index))
    else:
        rec.disable_timeline(TIMELINE_FRAME)


def time_column(times_ns: np.ndarray):
    """A `capture_time` index column for `send_columns`."""
    rr = import_rerun()
    return rr.TimeColumn(TIMELINE_TIME, timestamp=np.asarray(times_ns, np.int64).astype("datetime64[ns]"))


def send_scalars(rec, path: str, times_ns: np.ndarray, values: np.ndarray) -> None:
    """A whole time series in one chunk: `values` `(N,)` or `(N, k)` at `times_ns` on `capture_time`."""
    rr = import_rerun()
    if len(times_ns) == 0:
        return
    rec.send_columns(path, indexes=[time_column(times_ns)], columns=rr.Scalars.columns(scalars=np.asarray(values)))


@lru_cache(maxsize=1)
def heatmap_colors() -> np.ndarray:
    """RGBA colour of each position-map level 0..255 (inferno; transparent where the map is 0)."""
    import cv2

    bgr = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_INFERNO).reshape(256, 3)
    # Quadratic: the background (low probabilities) stays see-through, the peak stands out.
    alpha = np.rint(210 * (np.arange(256) / 255) ** 2).astype(np.uint8)
    return np.column_stack([bgr[:, ::-1], alpha])


def heatmap_levels(position_prob: np.ndarray, height: int, width: int) -> np.ndarray:
    """The position map (probabilities `(h, w)`) as uint8 levels at image resolution, one block per cell."""
    import cv2

    levels = np.rint(np.clip(position_prob, 0.0, 1.0) * 255).astype(np.uint8)
    return cv2.resize(levels, (width, height), interpolation=cv2.INTER_NEAREST)


def log_scene(rec, calibration: CameraCalibration | None, T_body_camera: Transform, model: bool) -> None:
    """The static part: axes, drone bodies, the camera frustum, heat-map colours, series styles."""
    rr = import_rerun()
    rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name in DRONES:
        rec.log(body(name), rr.TransformAxes3D(0.08), static=True)
        rec.log(f"{body(name)}/body", rr.Boxes3D(half_sizes=[DRONE_HALF_SIZE_M], colors=[DRONE_COLORS[name]],
                                                 labels=[name], fill_mode="Solid"), static=True)
        rec.log(setpoint(name), rr.SeriesLines(names=[f"{name} x", f"{name} y", f"{name} z"]), static=True)
        rec.log(tracking_error(name), rr.SeriesLines(colors=[DRONE_COLORS[name]], names=[f"{name} error"]),
                static=True)
    rec.log(CAMERA, rr.Transform3D(translation=T_body_camera.translation,
                                   quaternion=rr.Quaternion(xyzw=T_body_camera.quaternion)), static=True)
    if calibration is not None:
        log_pinhole(rec, calibration)
    rec.log(LED_COMMAND, rr.SeriesLines(colors=[(250, 200, 0)], names=["LED command"], interpolation_mode="StepAfter"),
            static=True)
    rec.log(LED_SWITCH, rr.SeriesPoints(colors=[(250, 120, 0)], names=["LED switch"], markers=["Diamond"],
                                        marker_sizes=[6.0]), static=True)
    rec.log(LED_LABEL, rr.SeriesLines(colors=[(160, 160, 160)], names=["LED label at frame"],
                                      interpolation_mode="StepAfter"), static=True)
    if model:
        rec.log(POSITION_MAP, rr.AnnotationContext(
            [rr.AnnotationInfo(i, f"p={i / 255:.2f}", tuple(int(c) for c in color))
             for i, color in enumerate(heatmap_colors())]), static=True)
        rec.log(LED_PROBABILITY, rr.SeriesLines(colors=PREDICTION_COLOR, names=["predicted P(LED on)"]), static=True)
        rec.log(PREDICTION_ERROR, rr.SeriesLines(colors=PREDICTION_COLOR, names=["prediction error [px]"]),
                static=True)


def log_pinhole(rec, calibration: CameraCalibration) -> None:
    """The observer camera as a pinhole (OpenCV axes: x right, y down, z forward)."""
    rr = import_rerun()
    rec.log(CAMERA, rr.Pinhole(image_from_camera=calibration.K, resolution=[calibration.width, calibration.height],
                               camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.4), static=True)


@dataclass
class FramePrediction:
    """What the model says about one frame, in that frame's pixels.

    Attributes:
        u: predicted target point, px.
        v: predicted target point, px.
        position_prob: the position map (sigmoid), `(h, w)` cells.
        led_prob: LED-on probability.
    """

    u: float
    v: float
    position_prob: np.ndarray
    led_prob: float


def log_frame(
    rec,
    index: int,
    capture_ns: int,
    image: np.ndarray,
    truth: tuple[float, float] | None = None,
    prediction: FramePrediction | None = None,
) -> None:
    """One camera frame with the true point (None: not in view) and optionally the model's output."""
    rr = import_rerun()
    set_frame_time(rec, capture_ns, index)
    rec.log(IMAGE, rr.Image(image))
    width = image.shape[1]
    rec.log(TRUTH, *marker(rr, truth, TRUTH_COLOR, "true", width))
    if prediction is None:
        return
    rec.log(PREDICTION, *marker(rr, (prediction.u, prediction.v), PREDICTION_COLOR, "predicted", width))
    levels = heatmap_levels(prediction.position_prob, image.shape[0], image.shape[1])
    rec.log(POSITION_MAP, rr.SegmentationImage(levels, opacity=1.0))
    rec.log(LED_PROBABILITY, rr.Scalars(float(prediction.led_prob)))
    if truth is not None:
        rec.log(PREDICTION_ERROR, rr.Scalars(float(np.hypot(prediction.u - truth[0], prediction.v - truth[1]))))


def marker(rr, uv: tuple[float, float] | None, color: tuple[int, int, int], label: str, image_width: int) -> list:
    """A point with a square outline around it (the outline leaves the target itself visible); empty for None."""
    if uv is None or not np.all(np.isfinite(uv)):
        return [rr.Points2D(np.zeros((0, 2))), rr.Boxes2D(centers=np.zeros((0, 2)), half_sizes=np.zeros((0, 2)))]
    half = max(6.0, MARKER_HALF_SIZE * image_width)
    return [rr.Points2D([uv], colors=[color], radii=[POINT_RADIUS_PX], labels=[label], show_labels=False),
            rr.Boxes2D(centers=[uv], half_sizes=[[half, half]], colors=[color], radii=[0.75])]


def log_pose(rec, name: str, position: np.ndarray, quaternion: np.ndarray) -> None:
    """A drone's pose in the world (at the time already set)."""
    rr = import_rerun()
    rec.log(body(name), rr.Transform3D(translation=np.asarray(position, float),
                                       quaternion=rr.Quaternion(xyzw=np.asarray(quaternion, float))))
