"""Frames per second per core of the simulated AI-deck camera at 320x320, full camera model.

Renders seeded random scenes of every environment (room, objects, target drone, LED glow, motion blur,
defocus, vignetting, noise, clipping) on one thread. Target: at least 200 frames/s.
Run: `python benchmarks/render.py [--frames 300] [--repeats 5]`.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np

from cfkit.sim.environments import environment_names
from cfkit.sim.scene import SceneRenderer, sample_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300, help="frames per environment and repeat")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"{'environment':12s} {'median fps':>10s} {'min':>7s} {'max':>7s}")
    overall = []
    for name in environment_names():
        scene_renderer = SceneRenderer(name)
        rng = np.random.default_rng(0)
        scenes = [sample_scene(scene_renderer, rng) for _ in range(args.frames)]
        for scene in scenes[:10]:
            scene_renderer.render(scene, rng)
        rates = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            for scene in scenes:
                scene_renderer.render(scene, rng)
            rates.append(args.frames / (time.perf_counter() - start))
        overall += rates
        print(f"{name:12s} {np.median(rates):10.0f} {min(rates):7.0f} {max(rates):7.0f}")
    median = float(np.median(overall))
    print(f"all: {median:.0f} frames/s on one core (target 200): {median / 200:.2f}x the target")


if __name__ == "__main__":
    main()
