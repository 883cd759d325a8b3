"""Is finding the simulated drone genuinely hard? Naive detectors' P30 on a seeded mixed-environment batch.

Two detectors a person might try first:
- brightest blob: smooth the frame, take the brightest pixel (finds lit LEDs... and lamps);
- template matching: normalised cross-correlation with rendered drones at three distances.

The world is hard enough when both localize the target within 30 px on fewer than half of the frames in
which it is visible. It also prints the LED gauges of `cfkit.learn.gauges` (can a fixed top-hat filter read
the LED state from the whole image, and from near the drone?): on a dataset directory given with `--dataset`,
else on a second batch of as many frames with the target 0.15-0.6 m away, resized to 96 px as `cfkit split`
does (sim-mini's profile, for which the targets are set). Each figure is printed against its
target with pass or fail. Run: `python benchmarks/realism.py [--frames 600] [--seed 0] [--dataset DIR]`.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from cfkit.geometry import Transform, quat_from_euler, quat_to_matrix
from cfkit.learn.gauges import LedGauges, describe_gauges, frame_gauges, led_gauges, verdict
from cfkit.sim.environments import environment_names
from cfkit.sim.renderer import TargetView
from cfkit.sim.scene import SceneRenderer, sample_scene


def brightest_blob(frame: np.ndarray) -> tuple[float, float]:
    smooth = cv2.GaussianBlur(frame.astype(np.float32), (0, 0), 2.0)
    v, u = np.unravel_index(np.argmax(smooth), smooth.shape)
    return float(u), float(v)


def drone_templates(scene_renderer: SceneRenderer) -> list[np.ndarray]:
    """Drones rendered alone on mid-grey at 0.4, 0.8 and 1.5 m, seen level, LEDs off."""
    templates = []
    T_world_camera = Transform(np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float), [0, 0, 1.0])
    cal = scene_renderer.calibration
    for distance in (0.4, 0.8, 1.5):
        pose = Transform(quat_to_matrix(quat_from_euler(0, 0, 0.4)), [distance, 0, 1.0])
        result = scene_renderer.renderer.render(T_world_camera, [TargetView(pose)], background=False,
                                                with_coverage=True)
        image = result.radiance + 0.5 * (1 - result.coverage)
        u, v = cal.project(T_world_camera.inverse().apply(pose.translation)[None])[0]
        half = int(np.ceil(0.07 * cal.fx / distance))
        patch = image[int(v) - half:int(v) + half + 1, int(u) - half:int(u) + half + 1]
        templates.append((patch * 255).astype(np.float32))
    return templates


def template_match(frame: np.ndarray, templates: list[np.ndarray]) -> tuple[float, float]:
    best, best_uv = -np.inf, (0.0, 0.0)
    image = frame.astype(np.float32)
    for template in templates:
        score = cv2.matchTemplate(image, template, cv2.TM_CCOEFF_NORMED)
        _, value, _, loc = cv2.minMaxLoc(score)
        if value > best:
            half = template.shape[0] // 2
            best, best_uv = value, (loc[0] + half, loc[1] + half)
    return best_uv


def gauge_batch(renderers: list[SceneRenderer], frames: int, rng: np.random.Generator, size: int = 96,
                distance_range_m: tuple[float, float] = (0.15, 0.6)) -> LedGauges:
    """LED gauges of `frames` visible frames rendered as sim-mini's: the target close, resized to `size` px."""
    images, rows = [], []
    while len(images) < frames:
        scene_renderer = renderers[len(images) % len(renderers)]
        scene = sample_scene(scene_renderer, rng, distance_range_m)
        truth = scene_renderer.ground_truth(scene)
        frame = scene_renderer.render(scene, rng)
        if not truth.visible:
            continue
        scale = size / scene_renderer.calibration.width
        images.append(cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA))
        # Pixel centres: column u at full size lands at (u + 0.5) * scale - 0.5.
        rows.append(((truth.u + 0.5) * scale - 0.5, (truth.v + 0.5) * scale - 0.5, truth.distance_m, scene.leds[0]))
    u, v, distance, lit = (np.array(column) for column in zip(*rows, strict=True))
    fx = renderers[0].calibration.fx * size / renderers[0].calibration.width
    return frame_gauges(np.stack(images), u, v, distance, lit, fx, f"{frames} frames at {size} px, "
                        f"{distance_range_m[0]}-{distance_range_m[1]} m")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dataset", help="dataset directory to compute the LED gauges on (its Q and T_u)")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    renderers = [SceneRenderer(name) for name in environment_names()]
    templates = drone_templates(renderers[0])
    hits = {"brightest blob": [], "template matching": []}
    by_led = {"brightest blob": {True: [], False: []}, "template matching": {True: [], False: []}}
    while len(hits["brightest blob"]) < args.frames:
        scene_renderer = renderers[len(hits["brightest blob"]) % len(renderers)]
        scene = sample_scene(scene_renderer, rng)
        truth = scene_renderer.ground_truth(scene)
        frame = scene_renderer.render(scene, rng)
        if not truth.visible:
            continue
        for name, (u, v) in (("brightest blob", brightest_blob(frame)),
                             ("template matching", template_match(frame, templates))):
            hit = float(np.hypot(u - truth.u, v - truth.v) < 30.0)
            hits[name].append(hit)
            by_led[name][scene.leds[0]].append(hit)
    print(f"{args.frames} visible frames, environments {', '.join(environment_names())}, seed {args.seed}")
    for name, values in hits.items():
        print(f"{name:18s} P30 = {np.mean(values):.3f}  (LEDs on {np.mean(by_led[name][True]):.3f}, "
              f"off {np.mean(by_led[name][False]):.3f})  target < 0.5  {verdict(np.mean(values) < 0.5)}")
    if args.dataset:
        for split in ("Q", "T_u"):
            print(describe_gauges(led_gauges(args.dataset, split)))
    else:
        print(describe_gauges(gauge_batch(renderers, args.frames, rng)))


if __name__ == "__main__":
    main()
