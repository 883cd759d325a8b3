"""Procedural textures and sprites for the simulated rooms.

A `Canvas` is a float32 radiance image addressed in metres (x right, y down from its top-left corner),
so room builders describe walls and objects at their real sizes. Radiance is relative: 1.0 is a white
surface under the room's light; lamps, windows and screens go well above 1 and saturate the camera.
"""

from __future__ import annotations

import cv2
import numpy as np


def smooth_noise(shape: tuple[int, int], cell_px: float, rng: np.random.Generator) -> np.ndarray:
    """Value noise in [-1, 1] with features about `cell_px` pixels across."""
    h, w = shape
    gh = max(2, int(np.ceil(h / cell_px)) + 2)
    gw = max(2, int(np.ceil(w / cell_px)) + 2)
    grid = rng.uniform(-1.0, 1.0, size=(gh, gw)).astype(np.float32)
    big = cv2.resize(grid, (int(gw * cell_px), int(gh * cell_px)), interpolation=cv2.INTER_CUBIC)
    return np.clip(big[:h, :w], -1.0, 1.0)


def fractal_noise(shape: tuple[int, int], cell_px: float, rng: np.random.Generator, octaves: int = 4) -> np.ndarray:
    """Sum of value-noise octaves, roughly in [-1, 1]."""
    total = np.zeros(shape, np.float32)
    amplitude, norm = 1.0, 0.0
    cell = cell_px
    for _ in range(octaves):
        if cell < 1.0:
            break
        total += amplitude * smooth_noise(shape, cell, rng)
        norm += amplitude
        amplitude *= 0.5
        cell /= 2.0
    return total / max(norm, 1e-6)


class Canvas:
    """A radiance image with drawing helpers in metric coordinates.

    With `with_alpha`, every shape drawn also marks its coverage in `alpha`, which is how sprites (objects
    that stand free in the room) get their outline.

    Args:
        width_m: canvas width, m.
        height_m: canvas height, m.
        px_per_m: resolution, pixels per metre.
        base: initial radiance.
        rng: random source for everything drawn on it.
        with_alpha: keep a coverage plane (starts fully transparent).
    """

    def __init__(
        self,
        width_m: float,
        height_m: float,
        px_per_m: float,
        base: float,
        rng: np.random.Generator,
        with_alpha: bool = False,
    ):
        self.px_per_m = float(px_per_m)
        self.width_m = float(width_m)
        self.height_m = float(height_m)
        self.rng = rng
        shape = (max(1, round(height_m * px_per_m)), max(1, round(width_m * px_per_m)))
        self.image = np.full(shape, base, np.float32)
        self.alpha = np.zeros(shape, np.float32) if with_alpha else None

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape  # type: ignore[return-value]

    def px(self, metres: float) -> int:
        return round(metres * self.px_per_m)

    def _fixed(self, metres: float) -> int:
        # cv2 drawing with shift=4: coordinates in 1/16 pixel.
        return round(metres * self.px_per_m * 16)

    def _draw(self, draw, value: float) -> None:
        draw(self.image, float(value))
        if self.alpha is not None:
            draw(self.alpha, 1.0)

    def _slices(self, x: float, y: float, w: float, h: float) -> tuple[slice, slice] | None:
        x0, y0 = self.px(x), self.px(y)
        x1, y1 = max(x0 + 1, self.px(x + w)), max(y0 + 1, self.px(y + h))
        x0, y0 = max(0, x0), max(0, y0)
        x1, y1 = min(self.shape[1], x1), min(self.shape[0], y1)
        if x1 <= x0 or y1 <= y0:
            return None
        return slice(y0, y1), slice(x0, x1)

    def rect(self, x: float, y: float, w: float, h: float, value: float, alpha: float = 1.0) -> None:
        """Fill an axis-aligned rectangle (top-left corner `x, y`, size `w x h`, metres)."""
        region = self._slices(x, y, w, h)
        if region is None:
            return
        patch = self.image[region]
        patch *= 1.0 - alpha
        patch += alpha * value
        if self.alpha is not None:
            cover = self.alpha[region]
            cover *= 1.0 - alpha
            cover += alpha

    def rect_noise(self, x: float, y: float, w: float, h: float, value: float, amplitude: float, cell_m: float) -> None:
        """Fill a rectangle with `value` modulated by value noise of relative `amplitude`."""
        region = self._slices(x, y, w, h)
        if region is None:
            return
        patch = self.image[region]
        noise = smooth_noise(patch.shape, max(1.0, cell_m * self.px_per_m), self.rng)
        patch[:] = value * (1.0 + amplitude * noise)
        if self.alpha is not None:
            self.alpha[region] = 1.0

    def frame(self, x: float, y: float, w: float, h: float, thickness: float, value: float) -> None:
        """Outline of a rectangle, `thickness` metres wide."""
        self.rect(x, y, w, thickness, value)
        self.rect(x, y + h - thickness, w, thickness, value)
        self.rect(x, y, thickness, h, value)
        self.rect(x + w - thickness, y, thickness, h, value)

    def circle(self, x: float, y: float, radius: float, value: float) -> None:
        """Filled disk centred at `x, y` (metres)."""
        centre, r = (self._fixed(x), self._fixed(y)), max(1, self._fixed(radius))
        self._draw(lambda img, val: cv2.circle(img, centre, r, val, -1, cv2.LINE_AA, 4), value)

    def ring(self, x: float, y: float, radius: float, thickness: float, value: float) -> None:
        """Circle outline."""
        centre, r, t = (self._fixed(x), self._fixed(y)), max(1, self._fixed(radius)), max(1, self.px(thickness))
        self._draw(lambda img, val: cv2.circle(img, centre, r, val, t, cv2.LINE_AA, 4), value)

    def line(self, x0: float, y0: float, x1: float, y1: float, thickness: float, value: float) -> None:
        """Straight line between two points (metres)."""
        a, b = (self._fixed(x0), self._fixed(y0)), (self._fixed(x1), self._fixed(y1))
        t = max(1, self.px(thickness))
        self._draw(lambda img, val: cv2.line(img, a, b, val, t, cv2.LINE_AA, 4), value)

    def polygon(self, points_m: list[tuple[float, float]], value: float) -> None:
        """Filled polygon through points in metres."""
        pts = np.array([[self._fixed(x), self._fixed(y)] for x, y in points_m], np.int32)
        self._draw(lambda img, val: cv2.fillPoly(img, [pts], val, cv2.LINE_AA, 4), value)

    def glow(self, x: float, y: float, radius: float, peak: float) -> None:
        """Add a soft Gaussian light spot (reflections, light pools)."""
        sigma = max(1.0, radius * self.px_per_m)
        half = int(3 * sigma)
        cx, cy = self.px(x), self.px(y)
        y0, y1 = max(0, cy - half), min(self.shape[0], cy + half + 1)
        x0, x1 = max(0, cx - half), min(self.shape[1], cx + half + 1)
        if y1 <= y0 or x1 <= x0:
            return
        yy, xx = np.mgrid[y0:y1, x0:x1]
        self.image[y0:y1, x0:x1] += peak * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sigma * sigma))

    def modulate(self, amplitude: float, cell_m: float, octaves: int = 3) -> None:
        """Multiply the whole canvas by `1 + amplitude * noise` (dirt, uneven light)."""
        noise = fractal_noise(self.shape, max(1.0, cell_m * self.px_per_m), self.rng, octaves)
        self.image *= 1.0 + amplitude * noise

    def grain(self, amplitude: float) -> None:
        """Per-texel grain (fabric, concrete, carpet)."""
        self.image *= 1.0 + amplitude * self.rng.standard_normal(self.shape).astype(np.float32)

    def vertical_gradient(self, top: float, bottom: float) -> None:
        """Multiply by a top-to-bottom light falloff."""
        self.image *= np.linspace(top, bottom, self.shape[0], dtype=np.float32)[:, None]

    def sprite(self) -> np.ndarray:
        """This canvas as a premultiplied `(h, w, 2)` sprite image (radiance * alpha, alpha)."""
        if self.alpha is None:
            raise ValueError("only a canvas made with_alpha=True is a sprite")
        a = np.clip(self.alpha, 0.0, 1.0)
        return np.dstack([self.image * a, a]).astype(np.float32)


# --- Reusable pieces of furniture, painted on a canvas ------------------------------------------------------


def paint_bookshelf(c: Canvas, x: float, y: float, w: float, h: float, shelves: int) -> None:
    """A bookshelf: dark frame, boards, rows of books of random width, height and tone."""
    rng = c.rng
    c.rect(x, y, w, h, 0.18)
    board = 0.025
    row_h = (h - board) / shelves
    for i in range(shelves):
        top = y + board + i * row_h
        c.rect(x, top + row_h - board, w, board, 0.45)
        bx = x + 0.02
        while bx < x + w - 0.04:
            bw = rng.uniform(0.015, 0.06)
            bh = rng.uniform(0.55, 0.92) * (row_h - board)
            if rng.random() < 0.1:
                bx += rng.uniform(0.03, 0.12)  # a gap, or a leaning book
                continue
            c.rect(bx, top + row_h - board - bh, bw, bh, rng.uniform(0.08, 0.85))
            bx += bw + 0.002
    c.frame(x, y, w, h, 0.03, 0.3)


def paint_poster(c: Canvas, x: float, y: float, w: float, h: float) -> None:
    """A poster or framed print: blocks, stripes and 'text' lines of random tone."""
    rng = c.rng
    c.rect(x, y, w, h, rng.uniform(0.5, 0.9))
    for _ in range(rng.integers(3, 8)):
        bw, bh = rng.uniform(0.1, 0.6) * w, rng.uniform(0.05, 0.4) * h
        c.rect(x + rng.uniform(0, w - bw), y + rng.uniform(0, h - bh), bw, bh, rng.uniform(0.05, 1.0))
    for i in range(rng.integers(2, 8)):
        ly = y + h * (0.7 + 0.04 * i)
        if ly < y + h - 0.02:
            c.rect(x + 0.05 * w, ly, rng.uniform(0.3, 0.9) * w, 0.006, 0.1)
    c.frame(x, y, w, h, 0.012, 0.12)


def paint_window(c: Canvas, x: float, y: float, w: float, h: float, brightness: float, blinds: bool) -> None:
    """A window onto a bright outside, with mullions and optional half-closed blinds."""
    rng = c.rng
    c.rect_noise(x, y, w, h, brightness, 0.25, 0.4)
    # Trees and buildings outside: dark silhouettes at the bottom of the pane.
    for _ in range(rng.integers(2, 6)):
        bw = rng.uniform(0.1, 0.5) * w
        bh = rng.uniform(0.1, 0.45) * h
        c.rect(x + rng.uniform(0, w - bw), y + h - bh, bw, bh, brightness * rng.uniform(0.15, 0.5))
    if blinds:
        slat = 0.035
        covered = rng.uniform(0.2, 0.8) * h
        yy = y
        while yy < y + covered:
            c.rect(x, yy, w, slat * 0.7, 0.8)
            yy += slat
    c.frame(x, y, w, h, 0.05, 0.55)
    c.rect(x + w / 2 - 0.025, y, 0.05, h, 0.55)
    c.rect(x, y + h * 0.45, w, 0.04, 0.55)


def paint_door(c: Canvas, x: float, floor_y: float, w: float, value: float) -> None:
    """A door with frame, panels and handle, standing on `floor_y`."""
    h = 2.05
    c.rect(x - 0.05, floor_y - h - 0.05, w + 0.1, h + 0.05, value * 0.6)
    c.rect_noise(x, floor_y - h, w, h, value, 0.05, 0.3)
    c.frame(x + 0.1, floor_y - h + 0.15, w - 0.2, h * 0.4, 0.02, value * 0.75)
    c.frame(x + 0.1, floor_y - h * 0.5, w - 0.2, h * 0.4, 0.02, value * 0.75)
    c.rect(x + w - 0.14, floor_y - 1.08, 0.1, 0.025, 0.9)
    c.circle(x + w - 0.12, floor_y - 1.0, 0.012, 0.06)


def paint_whiteboard(c: Canvas, x: float, y: float, w: float, h: float) -> None:
    """A whiteboard with scribbles."""
    rng = c.rng
    c.rect(x, y, w, h, 1.05)
    c.frame(x, y, w, h, 0.02, 0.55)
    for _ in range(rng.integers(8, 25)):
        x0, y0 = x + rng.uniform(0.05, w - 0.05), y + rng.uniform(0.05, h - 0.05)
        c.line(x0, y0, x0 + rng.uniform(-0.3, 0.3), y0 + rng.uniform(-0.08, 0.08), 0.004, rng.uniform(0.05, 0.4))
    c.rect(x, y + h, w, 0.04, 0.4)


def paint_socket(c: Canvas, x: float, y: float) -> None:
    """A small power outlet or light switch: a dark-on-light speck."""
    c.rect(x, y, 0.08, 0.08, 0.85)
    c.circle(x + 0.025, y + 0.04, 0.006, 0.05)
    c.circle(x + 0.055, y + 0.04, 0.006, 0.05)


def paint_mocap_camera(c: Canvas, x: float, y: float, ring: float) -> None:
    """A motion-capture camera seen from the front: dark body and a ring of bright strobe LEDs."""
    c.rect(x - 0.06, y - 0.05, 0.12, 0.1, 0.06)
    c.circle(x, y, 0.03, 0.02)
    for k in range(12):
        a = 2 * np.pi * k / 12
        c.circle(x + 0.038 * np.cos(a), y + 0.038 * np.sin(a), 0.005, ring)


def paint_monitor(c: Canvas, x: float, y: float, w: float, h: float, brightness: float) -> None:
    """A computer screen showing windows and text."""
    rng = c.rng
    c.rect(x - 0.015, y - 0.015, w + 0.03, h + 0.03, 0.05)
    c.rect(x, y, w, h, brightness * rng.uniform(0.2, 0.9))
    for _ in range(rng.integers(2, 6)):
        ww, wh = rng.uniform(0.2, 0.7) * w, rng.uniform(0.2, 0.7) * h
        wx, wy = x + rng.uniform(0, w - ww), y + rng.uniform(0, h - wh)
        c.rect(wx, wy, ww, wh, brightness * rng.uniform(0.1, 1.0))
        for i in range(int(wh / 0.015)):
            if rng.random() < 0.7:
                c.rect(wx + 0.01, wy + 0.01 + i * 0.015, ww * rng.uniform(0.2, 0.9), 0.004, brightness * 0.05)
