"""The running simulated world: observer and target Crazyflies in a room, stepped in time.

`SimWorld` is the one object behind every simulated port: `cfkit sim generate` steps it in virtual time,
`cfkit sim serve` in real time. It holds the drones' dynamics, the target's `led.bitmask`, the exposure
setting, and renders the observer's camera frame of the current instant.
"""

from __future__ import annotations

import numpy as np

from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.leds import ALL_OFF, ALL_ON, led_states
from cfkit.sim.dynamics import DroneDynamics, DynamicsParams
from cfkit.sim.renderer import TargetView
from cfkit.sim.scene import GroundTruth, Scene, SceneRenderer


class SimWorld:
    """Two simulated Crazyflies (observer and target) in one environment.

    Args:
        environment: room name (see `cfkit sim envs`).
        seed: seeds the drones' wobble and the camera noise; same seed and same commands, same frames.
        calibration: observer camera calibration (default: AI-deck, 320x320).
        T_body_camera: observer camera extrinsics (default: AI-deck on a Crazyflie 2.1).
        exposure: index into `cfkit.exposure.EXPOSURES`.
        flying: start both drones hovering (True) or landed on the floor (False).
        params: dynamics of both drones.
    """

    def __init__(
        self,
        environment: str = "mocap-lab",
        seed: int = 0,
        calibration: CameraCalibration | None = None,
        T_body_camera: Transform | None = None,
        exposure: int = 1,
        flying: bool = True,
        params: DynamicsParams | None = None,
    ):
        self.scene_renderer = SceneRenderer(environment, calibration, T_body_camera)
        env = self.scene_renderer.environment
        seeds = np.random.SeedSequence(seed).spawn(3)
        self._frame_rng = np.random.default_rng(seeds[0])
        centre = (env.flight_min + env.flight_max) / 2
        height = 1.0 if flying else 0.0
        self.observer = DroneDynamics(
            [centre[0] - 0.6, centre[1], height], 0.0, params, np.random.default_rng(seeds[1]), flying
        )
        self.target = DroneDynamics(
            [centre[0] + 0.6, centre[1], height], np.pi, params, np.random.default_rng(seeds[2]), flying
        )
        self.led_bitmask = ALL_OFF
        self.exposure = exposure
        self.time_s = 0.0
        # Drones that stand in the room without flying: drawn in every frame, never labelled (distractors a
        # benchmark places, e.g. a lit decoy beside the target's path).
        self.decoys: list[TargetView] = []

    @property
    def calibration(self) -> CameraCalibration:
        return self.scene_renderer.calibration

    @property
    def T_body_camera(self) -> Transform:
        return self.scene_renderer.T_body_camera

    def step(self, dt: float) -> None:
        """Advance both drones by `dt` seconds."""
        self.observer.step(dt)
        self.target.step(dt)
        self.time_s += dt

    def scene(self) -> Scene:
        """The current instant as a `Scene`."""
        return Scene(
            T_world_observer=self.observer.pose,
            T_world_target=self.target.pose,
            leds=led_states(self.led_bitmask),
            exposure=self.exposure,
            observer_velocity=self.observer.state.velocity.copy(),
            observer_angular_velocity=self.observer.angular_velocity_world,
            target_velocity=self.target.state.velocity.copy(),
            others=tuple(self.decoys),
        )

    def place_decoy(self, beside_m: float, up_m: float = 0.0) -> TargetView:
        """Stand a Crazyflie with its four LEDs lit `beside_m` from the target across the observer's line of sight
        (to the observer's left for positive values) and `up_m` above it, turned as the target is; drawn in
        every frame from now on, never flown or labelled. Call under the runtime's lock while the world runs."""
        target, observer = self.target.pose, self.observer.pose.translation
        across = target.translation[:2] - observer[:2]
        left = np.array([-across[1], across[0], 0.0]) / np.linalg.norm(across)
        decoy = TargetView(Transform(target.rotation, target.translation + beside_m * left + [0.0, 0.0, up_m]),
                           led_states(ALL_ON))
        self.decoys.append(decoy)
        return decoy

    def render(self, scene: Scene | None = None) -> np.ndarray:
        """The observer's uint8 camera frame of `scene` (default: the current instant)."""
        return self.scene_renderer.render(scene or self.scene(), self._frame_rng)

    def ground_truth(self, scene: Scene | None = None) -> GroundTruth:
        """Where the target is in the observer's image, whether it is visible, and how far."""
        return self.scene_renderer.ground_truth(scene or self.scene())
