"""Contact sheets of simulated frames, to look at what the camera sees."""

from __future__ import annotations

import math
import zlib

import cv2
import numpy as np

from cfkit.exposure import EXPOSURES
from cfkit.sim.scene import SceneRenderer, sample_scene

_LABEL_H = 18


def render_previews(environment: str, seed: int, count: int) -> tuple[list[np.ndarray], list[dict]]:
    """Render `count` random scenes of one environment, drawn from `seed` and the environment's name.

    Returns:
        The frames and, per frame, its annotation (`u`, `v`, `visible`, `distance_m`, `led_on`, `exposure`).
    """
    scene_renderer = SceneRenderer(environment)
    # Each room its own draws at one seed, the same on every run: CRC-32 of the name, not the salted hash().
    rng = np.random.default_rng([seed, zlib.crc32(environment.encode())])
    frames, notes = [], []
    for _ in range(count):
        scene = sample_scene(scene_renderer, rng)
        frames.append(scene_renderer.render(scene, rng))
        truth = scene_renderer.ground_truth(scene)
        notes.append(
            {
                "u": truth.u,
                "v": truth.v,
                "visible": truth.visible,
                "distance_m": truth.distance_m,
                "led_on": all(scene.leds),
                "exposure": EXPOSURES[scene.exposure].name,
            }
        )
    return frames, notes


def contact_sheet(frames: list[np.ndarray], notes: list[dict] | None = None) -> np.ndarray:
    """Tile frames into one grayscale image; with `notes`, mark the true target point and print its state."""
    count = len(frames)
    cols = math.ceil(math.sqrt(count))
    rows = math.ceil(count / cols)
    h, w = frames[0].shape
    cell_h = h + (_LABEL_H if notes else 0)
    sheet = np.full((rows * cell_h + 2 * (rows + 1), cols * w + 2 * (cols + 1)), 40, np.uint8)
    for i, frame in enumerate(frames):
        r, c = divmod(i, cols)
        y0, x0 = 2 + r * (cell_h + 2), 2 + c * (w + 2)
        tile = frame.copy()
        if notes:
            note = notes[i]
            if np.isfinite(note["u"]):
                centre = (round(note["u"] * 16), round(note["v"] * 16))
                cv2.circle(tile, centre, 14 * 16, 255, 1, cv2.LINE_AA, 4)
                cv2.circle(tile, centre, 15 * 16, 0, 1, cv2.LINE_AA, 4)
            text = (f"LED {'on' if note['led_on'] else 'off'}  {note['distance_m']:.2f} m  {note['exposure']}"
                    f"{'' if note['visible'] else '  (out of view)'}")
            label = np.full((_LABEL_H, w), 20, np.uint8)
            cv2.putText(label, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, 230, 1, cv2.LINE_AA)
            sheet[y0 + h:y0 + h + _LABEL_H, x0:x0 + w] = label
        sheet[y0:y0 + h, x0:x0 + w] = tile
    return sheet
