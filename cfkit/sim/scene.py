"""A snapshot of the simulated world (both drones, LEDs, exposure) and how to turn it into a frame.

`Scene` is what every simulated camera frame is made from, whether the scene comes from the running
world (`SimWorld`) or is drawn at random for previews and benchmarks (`sample_scene`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cfkit.exposure import EXPOSURES
from cfkit.geometry.camera import CameraCalibration, target_image_point
from cfkit.geometry.frames import camera_extrinsics
from cfkit.geometry.transforms import Transform, quat_from_euler, quat_to_matrix
from cfkit.sim.environments import Environment, get_environment
from cfkit.sim.renderer import CameraMotion, Renderer, TargetView
from cfkit.sim.sensor import Sensor

# The label counts as visible between these distances (the paper's data spans 0.2 to 2 m).
VISIBLE_MIN_M = 0.15
VISIBLE_MAX_M = 3.0


@dataclass(frozen=True)
class Scene:
    """Everything a simulated frame depends on, apart from sensor noise.

    Attributes:
        T_world_observer: observer body pose.
        T_world_target: target body pose.
        leds: target LED positions on/off (front-left, front-right, back-left, back-right).
        exposure: index into `EXPOSURES`.
        observer_velocity: m/s, world.
        observer_angular_velocity: rad/s, world.
        target_velocity: m/s, world.
        others: more drones in view, drawn but not labelled (a lit decoy beside the target, `SimWorld.decoys`).
    """

    T_world_observer: Transform
    T_world_target: Transform
    leds: tuple[bool, bool, bool, bool]
    exposure: int
    observer_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    observer_angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    others: tuple[TargetView, ...] = ()


@dataclass(frozen=True)
class GroundTruth:
    """What the simulator knows about a frame (recorded on `/sim/ground_truth`, never used as labels).

    Attributes:
        u: target origin image column, px.
        v: target origin image row, px.
        visible: the origin is in front of the camera, inside the image and within range.
        distance_m: lens to target origin, m.
        T_camera_target: target pose in the camera frame.
    """

    u: float
    v: float
    visible: bool
    distance_m: float
    T_camera_target: Transform


class SceneRenderer:
    """Renderer, sensor, calibration and camera extrinsics bundled: scenes in, 8-bit frames out.

    Args:
        environment: room name or `Environment`.
        calibration: observer camera calibration (default: AI-deck at 320x320).
        T_body_camera: camera extrinsics (default: AI-deck on a Crazyflie).
    """

    def __init__(
        self,
        environment: str | Environment,
        calibration: CameraCalibration | None = None,
        T_body_camera: Transform | None = None,
    ):
        self.environment = get_environment(environment) if isinstance(environment, str) else environment
        self.calibration = calibration or CameraCalibration.aideck()
        self.T_body_camera = T_body_camera or camera_extrinsics()
        self.renderer = Renderer(self.environment, self.calibration)
        self.sensor = Sensor(self.calibration)

    def camera_pose(self, scene: Scene) -> Transform:
        """`T_world_camera` of a scene."""
        return scene.T_world_observer @ self.T_body_camera

    def ground_truth(self, scene: Scene) -> GroundTruth:
        """Label point, visibility, distance and relative pose of the target in a scene."""
        T_world_camera = self.camera_pose(scene)
        uv, visible, distance = target_image_point(
            self.calibration, T_world_camera, scene.T_world_target.translation, VISIBLE_MIN_M, VISIBLE_MAX_M
        )
        return GroundTruth(
            float(uv[0, 0]), float(uv[0, 1]), bool(visible[0]), float(distance[0]),
            T_world_camera.inverse() @ scene.T_world_target,
        )

    def render(self, scene: Scene, rng: np.random.Generator, others: tuple[TargetView, ...] = (),
               backdrop: np.ndarray | None = None) -> np.ndarray:
        """The uint8 camera frame of a scene; `rng` supplies the sensor noise.

        Args:
            scene: the scene.
            rng: the sensor noise's random source.
            others: more drones in the room beside the scene's target and its `others`.
            backdrop: radiance of the renderer's canvas drawn instead of the room (`Renderer.render`).
        """
        exposure = EXPOSURES[scene.exposure]
        result = self.renderer.render(
            self.camera_pose(scene),
            [TargetView(scene.T_world_target, scene.leds, scene.target_velocity), *scene.others, *others],
            CameraMotion(scene.observer_velocity, scene.observer_angular_velocity),
            exposure_s=exposure.exposure_ms / 1000.0,
            backdrop=backdrop,
        )
        return self.sensor.capture(result.radiance, scene.exposure, rng)


def place_in_view(
    calibration: CameraCalibration,
    T_world_camera: Transform,
    u: float,
    v: float,
    distance_m: float,
) -> np.ndarray:
    """World point at `distance_m` from the lens along the ray through pixel `(u, v)`."""
    ray = calibration.unproject(np.array([[u, v]]))[0]
    return T_world_camera.apply(ray / np.linalg.norm(ray) * distance_m)


def inside_room(environment: Environment, position: np.ndarray) -> bool:
    """Whether a drone at `position` (world, m) keeps clear of the room's walls, floor and ceiling."""
    return bool(np.all(position > environment.room_min + np.array([0.3, 0.3, 0.15]))
                and np.all(position < environment.room_max - np.array([0.3, 0.3, 0.3])))


def sample_scene(
    scene_renderer: SceneRenderer,
    rng: np.random.Generator,
    distance_range_m: tuple[float, float] = (0.2, 2.0),
    out_of_frame_margin: float = 0.08,
    leds: tuple[bool, bool, bool, bool] | None = None,
    exposure: int | None = None,
) -> Scene:
    """A random scene of the kind the recordings contain: the target somewhere in (or just out of) view.

    The observer floats somewhere in the room's flight volume with a random heading; the target sits at a
    random pixel (up to `out_of_frame_margin` of the image size outside it) and distance, inside the room,
    tilted and moving as a flying Crazyflie does. LEDs are all on or all off and the exposure is random unless
    given.
    """
    env = scene_renderer.environment
    cal = scene_renderer.calibration
    lo, hi = env.flight_min, env.flight_max
    for _ in range(1000):
        observer_position = rng.uniform(lo, hi)
        observer_q = quat_from_euler(*(rng.normal(0.0, np.deg2rad(2.0), 2)), rng.uniform(-np.pi, np.pi))
        T_world_observer = Transform(quat_to_matrix(observer_q), observer_position)
        T_world_camera = T_world_observer @ scene_renderer.T_body_camera
        m = out_of_frame_margin
        u = rng.uniform(-m, 1 + m) * cal.width - 0.5
        v = rng.uniform(-m, 1 + m) * cal.height - 0.5
        distance = rng.uniform(*distance_range_m)
        target_position = place_in_view(cal, T_world_camera, u, v, distance)
        if inside_room(env, target_position):
            break
    tilt = rng.normal(0.0, np.deg2rad(6.0), 2)
    target_q = quat_from_euler(tilt[0], tilt[1], rng.uniform(-np.pi, np.pi))
    if leds is None:
        on = bool(rng.random() < 0.5)
        leds = (on, on, on, on)
    return Scene(
        T_world_observer=T_world_observer,
        T_world_target=Transform(quat_to_matrix(target_q), target_position),
        leds=leds,
        exposure=int(rng.integers(0, len(EXPOSURES))) if exposure is None else exposure,
        observer_velocity=rng.normal(0.0, 0.15, 3),
        observer_angular_velocity=np.array([0.0, 0.0, rng.normal(0.0, 0.3)]),
        target_velocity=rng.normal(0.0, 0.3, 3),
    )
