"""Generated sets of frames with their labels: the synthetic set `T_s` and multi-drone test sets.

`T_s` (`render_synthetic`) is what EDNN pre-trains on: the target Crazyflie in random poses (distance,
bearing, yaw, a small roll and pitch, LEDs all on or all off) over random backgrounds that are none of the rooms'
scenes: value noise, tiles and stripes, patches cut from the rooms' texture atlases, furniture painted at random
(shelves, posters, windows, screens, motion-capture cameras), the rooms' free-standing objects, light pools and
point lights, at a random brightness and exposure. The drone is lit by a random room's ambient light.

A multi-drone set (`render_multi`) holds frames of the rooms as `cfkit sim generate` renders them, with several
target drones in view at once.

Frame `i` of a set with seed `K` derives from `(K, i)` alone, so the same seed gives the same frames whatever the
number of worker processes. Frames are rendered at the AI-deck's 320x320 and resized with `cv2.INTER_AREA`, as
`cfkit split` resizes recordings; labels are projected through the calibration of the resized image.

Over 400 lines: both generated sets share the scene renderer, the drone's random pose, the parallel frame loop
and the labels' assembly; the backdrops are drawn here because nothing else uses them.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from functools import cache

import cv2
import numpy as np

from cfkit.errors import ConfigError
from cfkit.exposure import EXPOSURE_NAMES, EXPOSURES
from cfkit.geometry.camera import CameraCalibration, target_image_point
from cfkit.geometry.transforms import Transform, quat_from_euler, quat_to_matrix
from cfkit.sim import textures
from cfkit.sim.environments import Environment, environment_names, get_environment
from cfkit.sim.renderer import TargetView
from cfkit.sim.scene import (
    VISIBLE_MAX_M,
    VISIBLE_MIN_M,
    Scene,
    SceneRenderer,
    inside_room,
    place_in_view,
    sample_scene,
)

CHUNK_FRAMES = 25  # frames per task of a worker process: small enough for a smooth progress bar
MIN_SEPARATION_M = 0.25  # between two drones of a multi-drone frame: centre to centre, about two drones apart
# ... and in the image at 320 px: the paper's 30 px, so that each target's neighbourhood holds it alone.
MIN_SEPARATION_PX_AT_320 = 30.0
_PLACEMENT_TRIES = 200


SYNTHETIC_DESCRIPTION = "synthetic frames of the target drone (T_s)"  # its dataset's manifest says so

@dataclass(frozen=True)
class SyntheticConfig:
    """Options of `cfkit sim synthetic`.

    Attributes:
        count: frames (the reference code's `ts.h5` holds about 800).
        size: side of the square frames written, px (a multiple of 8, at most 320).
        seed: frame `i` derives from `(seed, i)`.
        distance_range_m: lens to drone, m.
        led_on_fraction: share of frames with the four LEDs lit (the others have all four off).
        workers: parallel processes (the frames do not depend on it).
    """

    count: int = 800
    size: int = 96
    seed: int = 0
    distance_range_m: tuple[float, float] = (0.2, 2.0)
    led_on_fraction: float = 0.5
    workers: int = 1

    def __post_init__(self) -> None:
        _check_common(self.count, self.size, self.distance_range_m, self.workers)
        if not 0.0 <= self.led_on_fraction <= 1.0:
            raise ConfigError(f"the share of frames with lit LEDs must be within 0-1, got {self.led_on_fraction}")

    def to_dict(self) -> dict:
        """The settings as the dataset's manifest records them."""
        return {"command": "cfkit sim synthetic", **asdict(self)}


@dataclass(frozen=True)
class MultiConfig:
    """Options of `cfkit sim multi`.

    Attributes:
        count: frames.
        targets: drones in view in every frame (at least 2).
        size: side of the square frames written, px (a multiple of 8, at most 320).
        seed: frame `i` derives from `(seed, i)`.
        environments: rooms, frame `i` in `environments[i % n]`.
        distance_range_m: lens to each drone, m.
        workers: parallel processes (the frames do not depend on it).
    """

    count: int = 200
    targets: int = 2
    size: int = 96
    seed: int = 0
    environments: tuple[str, ...] = ("mocap-lab", "office", "warehouse")
    distance_range_m: tuple[float, float] = (0.3, 2.0)
    workers: int = 1

    def __post_init__(self) -> None:
        _check_common(self.count, self.size, self.distance_range_m, self.workers)
        if not 2 <= self.targets <= 6:
            raise ConfigError(f"--targets must be between 2 and 6, got {self.targets}")
        unknown = [e for e in self.environments if e not in environment_names()]
        if unknown or not self.environments:
            raise ConfigError(f"unknown environment {unknown[0] if unknown else '(none)'!r}; choose from "
                              f"{', '.join(environment_names())}")

    def to_dict(self) -> dict:
        """The settings as the dataset's manifest records them."""
        return {"command": "cfkit sim multi", **asdict(self), "environments": list(self.environments)}


def _check_common(count: int, size: int, distance_range_m: tuple[float, float], workers: int) -> None:
    if count < 1:
        raise ConfigError(f"--count must be at least 1, got {count}")
    if not (8 <= size <= 320 and size % 8 == 0):
        raise ConfigError(f"--size must be a multiple of 8 from 8 to 320 (the network's stride), got {size}")
    low, high = distance_range_m
    if not VISIBLE_MIN_M <= low < high <= VISIBLE_MAX_M:
        raise ConfigError(f"bad distance range {distance_range_m}: MIN,MAX within {VISIBLE_MIN_M:g}-"
                          f"{VISIBLE_MAX_M:g} m (where a label counts as visible), MIN < MAX")
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")


@dataclass
class GeneratedFrames:
    """A generated set: frames and their labels as a dataset directory's arrays hold them.

    Attributes:
        images: uint8 `[N, size, size]`.
        labels: per frame, of the (first) target: `u`, `v` (float32, px), `visible` (bool), `led` (int8: 1 on,
            0 off), `exposure` (int8, index into `exposures`), `distance` (float32, m), `pose` (float32 `[N, 7]`:
            position (m) and quaternion `(x, y, z, w)` in the camera frame), `sequence` (int32, index into
            `sources`).
        calibration: the camera calibration of `images`.
        exposures: exposure names, by index.
        sources: what each `sequence` index stands for (`sequence_id`, `environment`, `frames`, `simulated`).
        settings: the generator's settings (`SyntheticConfig.to_dict`, `MultiConfig.to_dict`).
        synthetic: the backgrounds are synthetic, not the rooms' scenes.
        targets: multi-drone sets only: every target's `u`, `v` (float32, px) and `visible` (bool), `[N, K]`.
    """

    images: np.ndarray
    labels: dict[str, np.ndarray]
    calibration: CameraCalibration
    exposures: tuple[str, ...]
    sources: list[dict]
    settings: dict
    synthetic: bool
    targets: dict[str, np.ndarray] | None = None


@cache
def _scene_renderer(environment: str) -> SceneRenderer:
    """The AI-deck's renderer in a room, built once per process."""
    return SceneRenderer(environment)


@dataclass
class _Frame:
    """One rendered frame at the output size with the label point of each of its drones."""

    image: np.ndarray
    uv: np.ndarray  # (K, 2) px
    visible: np.ndarray  # (K,)
    distance: np.ndarray  # (K,) m
    pose: np.ndarray  # (7,) the first drone in the camera frame
    led: int  # the first drone's
    exposure: int
    environment: int


def _finish(scene_renderer: SceneRenderer, scene: Scene, image: np.ndarray, positions: np.ndarray, size: int,
            environment: int) -> _Frame:
    """Resize a 320x320 frame to `size` and project the drones at `positions` (world, m) into it."""
    calibration = scene_renderer.calibration.scaled(size, size)
    if image.shape != (size, size):
        image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    T_world_camera = scene_renderer.camera_pose(scene)
    uv, visible, distance = target_image_point(calibration, T_world_camera, positions, VISIBLE_MIN_M, VISIBLE_MAX_M)
    T_camera_target = T_world_camera.inverse() @ scene.T_world_target
    pose = np.concatenate([T_camera_target.translation, T_camera_target.quaternion])
    return _Frame(image, uv, visible, distance, pose, int(all(scene.leds)), scene.exposure, environment)


def _drone_attitude(rng: np.random.Generator) -> np.ndarray:
    """A flying Crazyflie's rotation: any yaw, roll and pitch of a few degrees."""
    tilt = rng.normal(0.0, np.deg2rad(6.0), 2)
    return quat_to_matrix(quat_from_euler(tilt[0], tilt[1], rng.uniform(-np.pi, np.pi)))


def synthetic_frame(config: SyntheticConfig, index: int) -> _Frame:
    """Frame `index` of a synthetic set: the drone over a random backdrop."""
    rng = np.random.default_rng([config.seed, index])
    names = environment_names()
    environment = int(rng.integers(len(names)))  # whose ambient light falls on the drone
    scene_renderer = _scene_renderer(names[environment])
    calibration = scene_renderer.calibration
    width, height = scene_renderer.renderer.canvas_size
    backdrop = synthetic_backdrop((height, width), rng)
    # No room: the observer sits at the origin, level but for a little tilt, and the drone anywhere in view.
    tilt = rng.normal(0.0, np.deg2rad(3.0), 2)
    T_world_observer = Transform(quat_to_matrix(quat_from_euler(tilt[0], tilt[1], 0.0)), np.zeros(3))
    T_world_camera = T_world_observer @ scene_renderer.T_body_camera
    u, v = rng.uniform(0.0, calibration.width - 1.0), rng.uniform(0.0, calibration.height - 1.0)
    position = place_in_view(calibration, T_world_camera, u, v, rng.uniform(*config.distance_range_m))
    on = bool(rng.random() < config.led_on_fraction)
    scene = Scene(
        T_world_observer=T_world_observer,
        T_world_target=Transform(_drone_attitude(rng), position),
        leds=(on, on, on, on),
        exposure=int(rng.integers(len(EXPOSURES))),
        observer_velocity=rng.normal(0.0, 0.15, 3),
        observer_angular_velocity=np.array([0.0, 0.0, rng.normal(0.0, 0.3)]),
        target_velocity=rng.normal(0.0, 0.3, 3),
    )
    image = scene_renderer.render(scene, rng, backdrop=backdrop)
    return _finish(scene_renderer, scene, image, position[None], config.size, environment)


def multi_frame(config: MultiConfig, index: int) -> _Frame:
    """Frame `index` of a multi-drone set: `config.targets` drones in view in one of the rooms."""
    rng = np.random.default_rng([config.seed, index])
    environment = index % len(config.environments)
    scene_renderer = _scene_renderer(config.environments[environment])
    scene = sample_scene(scene_renderer, rng, config.distance_range_m, out_of_frame_margin=0.0)
    positions = [scene.T_world_target.translation]
    others = []
    for _ in range(config.targets - 1):
        position = _place_another(scene_renderer, scene, positions, config.distance_range_m, rng)
        positions.append(position)
        on = bool(rng.random() < 0.5)
        others.append(TargetView(Transform(_drone_attitude(rng), position), (on, on, on, on),
                                 rng.normal(0.0, 0.3, 3)))
    image = scene_renderer.render(scene, rng, tuple(others))
    return _finish(scene_renderer, scene, image, np.array(positions), config.size, environment)


def _place_another(scene_renderer: SceneRenderer, scene: Scene, placed: list[np.ndarray],
                   distance_range_m: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """A drone's position (world, m) in view, inside the room and apart from the drones `placed`."""
    calibration = scene_renderer.calibration
    T_world_camera = scene_renderer.camera_pose(scene)
    placed_uv = calibration.project(T_world_camera.inverse().apply(np.array(placed)))
    min_px = MIN_SEPARATION_PX_AT_320 * calibration.width / 320.0
    position = placed[0]
    for _ in range(_PLACEMENT_TRIES):
        uv = rng.uniform(0.0, [calibration.width - 1.0, calibration.height - 1.0])
        position = place_in_view(calibration, T_world_camera, uv[0], uv[1], rng.uniform(*distance_range_m))
        apart = (np.linalg.norm(np.array(placed) - position, axis=1).min() >= MIN_SEPARATION_M
                 and np.hypot(*(placed_uv - uv).T).min() >= min_px)
        if apart and inside_room(scene_renderer.environment, position):
            break
    return position


def synthetic_backdrop(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A random background radiance image of `shape` (height, width) that is none of the rooms' scenes.

    A base (value noise, tiles or stripes, or a patch of a room's texture atlas), then clutter painted on it at
    random (furniture, shapes, the rooms' free-standing objects), uneven light, light pools and point lights
    (the LED-like distractors every room has), at a random overall brightness.
    """
    height, width = shape
    px_per_m = rng.uniform(120.0, 500.0)  # how far away the backdrop seems: 0.7 to 3 m across
    canvas = textures.Canvas(width / px_per_m, height / px_per_m, px_per_m, rng.uniform(0.05, 0.9), rng)
    base = int(rng.integers(3))
    if base == 0:
        canvas.modulate(rng.uniform(0.2, 0.9), rng.uniform(0.02, 0.6), octaves=int(rng.integers(1, 5)))
    elif base == 1:
        _tiles(canvas, rng)
    else:
        canvas.image[:] = _atlas_patch(get_environment(str(rng.choice(environment_names()))), shape, rng)
    for _ in range(int(rng.integers(0, 10))):
        _clutter(canvas, rng)
    for _ in range(int(rng.integers(0, 3))):
        boards = get_environment(str(rng.choice(environment_names()))).billboards
        sprite = boards[int(rng.integers(len(boards)))].image  # painted at 120 px/m
        _paste_sprite(canvas.image, sprite, rng.uniform(0.3, 1.5) * px_per_m / 120.0, rng)
    if rng.random() < 0.5:
        canvas.vertical_gradient(rng.uniform(0.4, 1.6), rng.uniform(0.4, 1.6))
    for _ in range(int(rng.integers(0, 3))):
        canvas.glow(rng.uniform(0, canvas.width_m), rng.uniform(0, canvas.height_m), rng.uniform(0.05, 0.4),
                    rng.uniform(0.2, 1.5))
    for _ in range(int(rng.integers(0, 6))):  # status lights and glints: a bright dot is not the drone
        canvas.glow(rng.uniform(0, canvas.width_m), rng.uniform(0, canvas.height_m), rng.uniform(1.0, 1.6) / px_per_m,
                    rng.uniform(0.5, 4.0))
    canvas.grain(rng.uniform(0.0, 0.06))
    return np.maximum(canvas.image * np.float32(rng.lognormal(0.0, 0.45)), 0.0)


def _tiles(canvas: textures.Canvas, rng: np.random.Generator) -> None:
    """Tiles, planks or stripes of random tones."""
    columns, rows = rng.integers(1, 40, 2)
    if rng.random() < 0.5:  # stripes: one of the two runs across the whole canvas
        columns, rows = (1, rows) if rng.random() < 0.5 else (columns, 1)
    cell_w, cell_h = canvas.width_m / columns, canvas.height_m / rows
    gap = rng.uniform(0.0, 0.2) * min(cell_w, cell_h)
    for y in np.arange(0.0, canvas.height_m, cell_h):
        for x in np.arange(0.0, canvas.width_m, cell_w):
            canvas.rect(x, y, cell_w - gap, cell_h - gap, rng.uniform(0.05, 1.0))


def _atlas_patch(environment: Environment, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A patch of a room's textures, at a random scale, flipped or turned at random, resized to `shape`."""
    level = environment.atlas_levels[int(rng.integers(min(3, len(environment.atlas_levels))))]
    patch = level[:1, :1]
    for _ in range(10):  # the atlas has empty gaps between its faces: look for a patch that is mostly texture
        side = int(min(rng.uniform(0.5, 3.0) * max(shape), *level.shape))
        y, x = int(rng.integers(0, level.shape[0] - side + 1)), int(rng.integers(0, level.shape[1] - side + 1))
        patch = level[y:y + side, x:x + side]
        if np.mean(patch > 0) > 0.9:
            break
    patch = cv2.resize(patch, shape[::-1], interpolation=cv2.INTER_AREA if patch.shape[0] > shape[0]
                       else cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        patch = patch[:, ::-1]
    if rng.random() < 0.5:
        patch = patch[::-1]
    return patch


def _clutter(canvas: textures.Canvas, rng: np.random.Generator) -> None:
    """One piece of clutter at a random place and size: a shape or a piece of furniture."""
    x, y = rng.uniform(-0.2, 1.0) * canvas.width_m, rng.uniform(-0.2, 1.0) * canvas.height_m
    # At least 0.15 m: the painters draw margins and frames of a few centimetres.
    w, h = np.maximum(rng.uniform(0.05, 0.8, 2) * max(canvas.width_m, canvas.height_m), 0.15)
    kind = int(rng.integers(9))
    if kind == 0:
        canvas.rect(x, y, w, h, rng.uniform(0.02, 1.2))
    elif kind == 1:
        canvas.circle(x, y, w / 3, rng.uniform(0.02, 1.2))
    elif kind == 2:
        canvas.line(x, y, x + w, y + rng.uniform(-h, h), rng.uniform(0.003, 0.05), rng.uniform(0.02, 1.2))
    elif kind == 3:
        textures.paint_bookshelf(canvas, x, y, w, h, int(rng.integers(2, 6)))
    elif kind == 4:
        textures.paint_poster(canvas, x, y, w, h)
    elif kind == 5:
        textures.paint_window(canvas, x, y, w, h, rng.uniform(1.5, 5.0), bool(rng.random() < 0.5))
    elif kind == 6:
        textures.paint_whiteboard(canvas, x, y, w, h)
    elif kind == 7:
        textures.paint_monitor(canvas, x, y, w, h * 0.6, rng.uniform(0.8, 2.5))
    else:
        textures.paint_mocap_camera(canvas, x, y, rng.uniform(1.0, 6.0))


def _paste_sprite(image: np.ndarray, sprite: np.ndarray, scale: float, rng: np.random.Generator) -> None:
    """Lay a premultiplied `(h, w, 2)` sprite, scaled, at a random place over `image` (in place)."""
    h, w = max(1, round(sprite.shape[0] * scale)), max(1, round(sprite.shape[1] * scale))
    sprite = cv2.resize(sprite, (w, h), interpolation=cv2.INTER_AREA)
    y, x = int(rng.integers(-h // 2, image.shape[0] - h // 2)), int(rng.integers(-w // 2, image.shape[1] - w // 2))
    y0, x0, y1, x1 = max(0, y), max(0, x), min(image.shape[0], y + h), min(image.shape[1], x + w)
    if y1 <= y0 or x1 <= x0:
        return
    part = sprite[y0 - y:y1 - y, x0 - x:x1 - x]
    roi = image[y0:y1, x0:x1]
    roi *= 1.0 - part[..., 1]
    roi += part[..., 0]


def _render_chunk(frame: Callable[[object, int], _Frame], config: object, start: int, stop: int) -> list[_Frame]:
    return [frame(config, index) for index in range(start, stop)]


def _render(frame: Callable, config: SyntheticConfig | MultiConfig,
            on_progress: Callable[[int, int], None] | None) -> list[_Frame]:
    """Every frame of a set, in index order (in `config.workers` processes)."""
    starts = range(0, config.count, CHUNK_FRAMES)
    frames: list[_Frame] = []

    def done(chunk: list[_Frame]) -> None:
        frames.extend(chunk)
        if on_progress is not None:
            on_progress(len(frames), config.count)

    if config.workers == 1:
        for start in starts:
            done(_render_chunk(frame, config, start, min(start + CHUNK_FRAMES, config.count)))
    else:
        with ProcessPoolExecutor(max_workers=config.workers) as pool:
            futures = [pool.submit(_render_chunk, frame, config, start, min(start + CHUNK_FRAMES, config.count))
                       for start in starts]
            for future in futures:  # in order: frame i stays row i
                done(future.result())
    return frames


def _generated(frames: list[_Frame], size: int, sources: list[dict], settings: dict, synthetic: bool,
               targets: bool) -> GeneratedFrames:
    """The arrays of a set's frames."""
    uv = np.array([f.uv for f in frames], np.float32)
    visible = np.array([f.visible for f in frames], bool)
    labels = {
        "u": uv[:, 0, 0], "v": uv[:, 0, 1], "visible": visible[:, 0],
        "led": np.array([f.led for f in frames], np.int8),
        "exposure": np.array([f.exposure for f in frames], np.int8),
        "distance": np.array([f.distance[0] for f in frames], np.float32),
        "pose": np.array([f.pose for f in frames], np.float32),
        "sequence": np.array([f.environment for f in frames], np.int32),
    }
    for index, source in enumerate(sources):
        source["frames"] = int(np.sum(labels["sequence"] == index))
    return GeneratedFrames(
        images=np.array([f.image for f in frames], np.uint8), labels=labels,
        calibration=CameraCalibration.aideck().scaled(size, size), exposures=EXPOSURE_NAMES, sources=sources,
        settings=settings, synthetic=synthetic,
        targets={"u": uv[..., 0], "v": uv[..., 1], "visible": visible} if targets else None)


def render_synthetic(config: SyntheticConfig,
                     on_progress: Callable[[int, int], None] | None = None) -> GeneratedFrames:
    """Render the synthetic set `T_s`: every frame with the drone in view, over a random backdrop.

    Args:
        config: the set.
        on_progress: called as `(frames done, frames total)`.
    """
    frames = _render(synthetic_frame, config, on_progress)
    # `sequence` is the room whose ambient light falls on the drone: one source per room.
    sources = [{"sequence": i, "sequence_id": f"synthetic-{name}", "environment": name, "simulated": True}
               for i, name in enumerate(environment_names())]
    return _generated(frames, config.size, sources, config.to_dict(), synthetic=True, targets=False)


def render_multi(config: MultiConfig, on_progress: Callable[[int, int], None] | None = None) -> GeneratedFrames:
    """Render a multi-drone set: `config.targets` drones in view in each frame of the rooms.

    Args:
        config: the set.
        on_progress: called as `(frames done, frames total)`.
    """
    frames = _render(multi_frame, config, on_progress)
    sources = [{"sequence": i, "sequence_id": f"multi-{name}", "environment": name, "simulated": True}
               for i, name in enumerate(config.environments)]
    return _generated(frames, config.size, sources, config.to_dict(), synthetic=False, targets=True)
