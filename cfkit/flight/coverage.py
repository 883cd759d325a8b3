"""Coverage of a sequence: where the target was in the image, how far, with which LED state.

Computed from labels (the projection of the target's pose), so it works the same for simulated and real
recordings. Reported after each sequence as a table and as a PNG.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DISTANCE_EDGES_M = np.array([0.2, 0.5, 0.8, 1.1, 1.4, 1.7, 2.0])


@dataclass
class Coverage:
    """Accumulates frames of one sequence.

    Attributes:
        width: image width, px.
        height: image height, px.
        grid: (columns, rows) of the image-plane occupancy grid.
    """

    width: int
    height: int
    grid: tuple[int, int] = (8, 8)
    frames: int = 0
    _u: list[float] = field(default_factory=list)
    _v: list[float] = field(default_factory=list)
    _distance: list[float] = field(default_factory=list)
    _led: list[int] = field(default_factory=list)

    def add(self, u: float, v: float, visible: bool, distance_m: float, led: int) -> None:
        """One frame: the target's image position, visibility, distance and LED label (1, 0, -1)."""
        self.frames += 1
        if visible:
            self._u.append(u)
            self._v.append(v)
            self._distance.append(distance_m)
            self._led.append(led)

    @property
    def visible(self) -> int:
        return len(self._u)

    def occupancy(self) -> np.ndarray:
        """Visible frames per grid cell, `(rows, columns)`."""
        cols, rows = self.grid
        counts, _, _ = np.histogram2d(self._v, self._u, bins=[rows, cols], range=[[0, self.height], [0, self.width]])
        return counts

    def distance_histogram(self) -> np.ndarray:
        counts, _ = np.histogram(np.clip(self._distance, DISTANCE_EDGES_M[0], DISTANCE_EDGES_M[-1]),
                                 bins=DISTANCE_EDGES_M)
        return counts

    def led_counts(self) -> dict[str, int]:
        led = np.asarray(self._led)
        return {"on": int((led == 1).sum()), "off": int((led == 0).sum()), "mixed": int((led == -1).sum())}

    def summary(self) -> dict:
        """Figures for the table: visible fraction, share of grid cells visited, LED balance."""
        occupancy = self.occupancy()
        return {
            "frames": self.frames,
            "visible": self.visible,
            "cells_covered": float((occupancy > 0).mean()) if self.visible else 0.0,
            "distance_m": (float(np.min(self._distance)), float(np.max(self._distance))) if self.visible else None,
            "led": self.led_counts(),
        }

    def save_png(self, path: str | Path, title: str = "") -> None:
        """Occupancy heat map, distance histogram and LED counts in one figure."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        # A fixed layout: tight_layout would cost more than simulating the frames of a short sequence.
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), gridspec_kw={"width_ratios": [1.1, 1, 0.6]})
        fig.subplots_adjust(left=0.06, right=0.98, bottom=0.16, top=0.82, wspace=0.3)
        image = axes[0].imshow(self.occupancy(), extent=[0, self.width, self.height, 0], cmap="viridis")
        axes[0].set_title("target position in the image (frames)")
        axes[0].set_xlabel("u [px]")
        axes[0].set_ylabel("v [px]")
        fig.colorbar(image, ax=axes[0], fraction=0.046)
        centres = (DISTANCE_EDGES_M[:-1] + DISTANCE_EDGES_M[1:]) / 2
        axes[1].bar(centres, self.distance_histogram(), width=0.25, color="tab:blue")
        axes[1].set_title("distance")
        axes[1].set_xlabel("camera to target [m]")
        counts = self.led_counts()
        axes[2].bar(list(counts), list(counts.values()), color=["gold", "dimgray", "tab:purple"])
        axes[2].set_title("LED state")
        fig.suptitle(f"{title}  ({self.visible} of {self.frames} frames with the target in view)")
        fig.savefig(path, dpi=72)
        plt.close(fig)
