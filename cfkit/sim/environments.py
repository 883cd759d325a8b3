"""Simulated rooms: a textured box (floor, ceiling, four walls) plus free-standing objects.

Each environment is built procedurally from its own fixed seed, so a room looks the same in every
sequence (as a real lab does) while the recording seed drives trajectories, lighting jitter and noise.
Rooms are full of what fools a naive drone detector: lamps and screens brighter than any LED, strobe
rings of motion-capture cameras, nets and shelves of fine high-contrast clutter, small dark objects, and
point lights the size and brightness of a lit Crazyflie LED (status lights, glints, strobes) on the walls, the
ceiling and the objects, drawn with the LEDs' own glow so that a bright dot does not mean "drone".

Over 400 lines: the three rooms' recipes (a page each) sit beside the types and props they are drawn with.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache

import cv2
import numpy as np

from cfkit.errors import ConfigError
from cfkit.sim import textures as tx
from cfkit.sim.textures import Canvas


@dataclass(frozen=True)
class Face:
    """One side of the room box and where its texture lies in the atlas.

    In mip level `L` the texture maps world point `P` on the face to atlas pixel
    `(x0 + ppm_L * sign_a * (P[axis_a] - ref_a), y0 + ppm_L * sign_b * (P[axis_b] - ref_b))`
    with `(x0, y0) = offsets[L]` and `ppm_L = px_per_m / 2**L`.
    """

    name: str
    axis: int  # the coordinate that is constant on this face
    plane: float  # its value, m
    axis_a: int
    sign_a: float
    ref_a: float
    axis_b: int
    sign_b: float
    ref_b: float
    offsets: tuple[tuple[int, int], ...]  # (x0, y0) of the texture in each mip level of the atlas
    corners: np.ndarray  # (4, 3) world, m


@dataclass(frozen=True)
class Billboard:
    """A free-standing object drawn as an upright card that turns about world z to face the camera.

    Attributes:
        position: centre of the card in the world, m.
        width_m: card width, m.
        height_m: card height, m.
        image: premultiplied `(h, w, 2)` sprite (radiance * alpha, alpha).
        lights: `(n, 3)` point lights on the card: offset right and up from its centre (m), intensity (the
            glow's peak radiance at 1 m).
    """

    position: np.ndarray
    width_m: float
    height_m: float
    image: np.ndarray
    lights: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class Environment:
    """A simulated room.

    Attributes:
        name: identifier used on the command line.
        description: one line for `cfkit sim envs`.
        room_min: corner of the room box with the smallest coordinates (floor at z = room_min[2]), m.
        room_max: opposite corner, m.
        atlas_levels: float32 radiance textures holding all six faces, at full resolution and then each
            level half the previous (mip levels, so that distant walls are filtered instead of aliased).
        px_per_m: texture resolution of level 0.
        faces: the six faces.
        billboards: free-standing objects.
        lights: `(n, 4)` point lights on the room's faces: world position (m) and intensity (the glow's peak
            radiance at 1 m).
        ambient: light falling on the drones, relative to a white wall's radiance.
        flight_min: corner of the volume in which the drones may fly, m.
        flight_max: opposite corner, m.
    """

    name: str
    description: str
    room_min: np.ndarray
    room_max: np.ndarray
    atlas_levels: tuple[np.ndarray, ...]
    px_per_m: float
    faces: tuple[Face, ...]
    billboards: tuple[Billboard, ...]
    lights: np.ndarray
    ambient: float
    flight_min: np.ndarray
    flight_max: np.ndarray


@dataclass
class _RoomPlan:
    size: tuple[float, float, float]
    px_per_m: float
    ambient: float
    flight_margin_m: float
    flight_height: tuple[float, float]
    floor: Callable[[Canvas], None]
    ceiling: Callable[[Canvas], None]
    walls: dict[str, Callable[[Canvas], None]]
    billboards: list[Billboard] = field(default_factory=list)


def _assemble(name: str, description: str, plan: _RoomPlan, rng: np.random.Generator) -> Environment:
    sx, sy, sz = plan.size
    lo = np.array([-sx / 2, -sy / 2, 0.0])
    hi = np.array([sx / 2, sy / 2, sz])
    ppm = plan.px_per_m
    # (name, axis, plane, axis_a, sign_a, ref_a, axis_b, sign_b, ref_b, width_m, height_m, painter)
    # Walls are painted as seen from inside the room: x to the viewer's right, y down from the ceiling.
    specs = [
        ("floor", 2, lo[2], 0, 1.0, lo[0], 1, 1.0, lo[1], sx, sy, plan.floor),
        ("ceiling", 2, hi[2], 0, 1.0, lo[0], 1, 1.0, lo[1], sx, sy, plan.ceiling),
        ("west", 0, lo[0], 1, 1.0, lo[1], 2, -1.0, hi[2], sy, sz, plan.walls["west"]),
        ("east", 0, hi[0], 1, -1.0, hi[1], 2, -1.0, hi[2], sy, sz, plan.walls["east"]),
        ("south", 1, lo[1], 0, -1.0, hi[0], 2, -1.0, hi[2], sx, sz, plan.walls["south"]),
        ("north", 1, hi[1], 0, 1.0, lo[0], 2, -1.0, hi[2], sx, sz, plan.walls["north"]),
    ]
    textures = []
    for spec in specs:
        canvas = Canvas(spec[9], spec[10], ppm, 0.5, rng)
        spec[11](canvas)
        textures.append(np.maximum(canvas.image, 0.0))
    atlas_levels, offsets = _pack_mip_levels(textures, MIP_LEVELS)
    faces = []
    for index, spec in enumerate(specs):
        fname, axis, plane, axis_a, sign_a, ref_a, axis_b, sign_b, ref_b = spec[:9]
        corners = []
        for a_val, b_val in [(0, 0), (spec[9], 0), (spec[9], spec[10]), (0, spec[10])]:
            point = np.zeros(3)
            point[axis] = plane
            point[axis_a] = ref_a + sign_a * a_val
            point[axis_b] = ref_b + sign_b * b_val
            corners.append(point)
        faces.append(
            Face(fname, axis, float(plane), axis_a, sign_a, float(ref_a), axis_b, sign_b, float(ref_b),
                 tuple(level[index] for level in offsets), np.array(corners))
        )
    # The distractor lights have a generator of their own, so adding them left the rooms' textures unchanged.
    lights_rng = np.random.default_rng(zlib.crc32(f"{name}:lights".encode()))
    # Brighter in bigger rooms (beacons, strobes seen from farther), so that they show alike in every room.
    gain = (np.hypot(sx, sy) / 2 / _REFERENCE_REACH_M) ** 2
    billboards = tuple(replace(board, lights=_card_lights(board, gain, lights_rng)) for board in plan.billboards)
    margin = plan.flight_margin_m
    return Environment(
        name=name,
        description=description,
        room_min=lo,
        room_max=hi,
        atlas_levels=atlas_levels,
        px_per_m=ppm,
        faces=tuple(faces),
        billboards=billboards,
        lights=_face_lights(lo, hi, billboards, gain, lights_rng),
        ambient=plan.ambient,
        flight_min=np.array([lo[0] + margin, lo[1] + margin, plan.flight_height[0]]),
        flight_max=np.array([hi[0] - margin, hi[1] - margin, plan.flight_height[1]]),
    )


# Point lights: intensities log-uniform between these (a lit LED is 0.3: 1.2 at 0.5 m), so that seen from 1-6 m
# they span what a lit LED shows at 0.15-0.6 m, from barely there to clipped; times (half the room's
# diagonal / _REFERENCE_REACH_M)^2.
_REFERENCE_REACH_M = 4.6  # the office's
_LIGHT_INTENSITY = (5.0, 100.0)
_LIGHTS_PER_M2 = 0.08
_LIGHTS_PER_CARD = (0, 3)


def _intensities(rng: np.random.Generator, n: int, gain: float) -> np.ndarray:
    return gain * np.exp(rng.uniform(*np.log(_LIGHT_INTENSITY), n))


def _face_lights(lo: np.ndarray, hi: np.ndarray, billboards: tuple[Billboard, ...], gain: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Point lights 1 cm in front of the walls and the ceiling, none behind a free-standing object."""
    lights = []
    for axis, side in ((0, 0), (0, 1), (1, 0), (1, 1), (2, 1)):
        other = [a for a in range(3) if a != axis]
        span = hi[other] - lo[other]
        n = rng.poisson(_LIGHTS_PER_M2 * span[0] * span[1])
        points = np.empty((n, 3))
        points[:, other] = rng.uniform(lo[other] + 0.2, hi[other] - 0.2, (n, 2))
        points[:, axis] = (hi[axis] - 0.01) if side else (lo[axis] + 0.01)
        lights.append(np.column_stack([points, _intensities(rng, n, gain)]))
    lights = np.concatenate(lights)
    hidden = np.zeros(len(lights), bool)
    for board in billboards:
        near = np.hypot(*(lights[:, :2] - board.position[:2]).T) < board.width_m / 2 + 0.5
        hidden |= near & (lights[:, 2] < board.position[2] + board.height_m / 2 + 0.1)
    return lights[~hidden]


def _card_lights(board: Billboard, gain: float, rng: np.random.Generator) -> np.ndarray:
    """Point lights at random opaque spots of a free-standing object's card."""
    rows, cols = np.nonzero(board.image[..., 1] > 0.5)
    n = int(rng.integers(*_LIGHTS_PER_CARD))
    if not len(rows):
        return np.zeros((0, 3))
    pick = rng.integers(0, len(rows), n)
    sh, sw = board.image.shape[:2]
    right = (cols[pick] + 0.5) / sw * board.width_m - board.width_m / 2
    up = board.height_m / 2 - (rows[pick] + 0.5) / sh * board.height_m
    return np.column_stack([right, up, _intensities(rng, n, gain)])


MIP_LEVELS = 4
_PAD = 2  # replicated border around each face texture, so bilinear lookups never bleed into a neighbour


def _pack_mip_levels(
    textures: list[np.ndarray], levels: int
) -> tuple[tuple[np.ndarray, ...], list[list[tuple[int, int]]]]:
    """Stack face textures into one atlas per mip level; returns the atlases and per-level face offsets."""
    atlases, offsets = [], []
    current = textures
    for level in range(levels):
        if level:
            current = [cv2.pyrDown(t) for t in current]
        padded = [np.pad(t, _PAD, mode="edge") for t in current]
        atlas = np.zeros((sum(t.shape[0] for t in padded), max(t.shape[1] for t in padded)), np.float32)
        level_offsets = []
        y = 0
        for t in padded:
            atlas[y:y + t.shape[0], : t.shape[1]] = t
            level_offsets.append((_PAD, y + _PAD))
            y += t.shape[0]
        atlases.append(atlas)
        offsets.append(level_offsets)
    return tuple(atlases), offsets


def _billboard(position, width_m, height_m, painter: Callable[[Canvas], None], rng, ppm: float = 120.0) -> Billboard:
    canvas = Canvas(width_m, height_m, ppm, 0.0, rng, with_alpha=True)
    painter(canvas)
    return Billboard(np.array(position, dtype=float), width_m, height_m, canvas.sprite())


# --- Free-standing objects ------------------------------------------------------------------------------------


def _desk_with_monitor(rng: np.random.Generator, screen: float) -> Callable[[Canvas], None]:
    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        top = h - 0.75
        c.rect(0.0, top, w, 0.04, rng.uniform(0.3, 0.6))  # desk top
        c.rect(0.03, top, 0.05, 0.75, 0.15)  # legs
        c.rect(w - 0.08, top, 0.05, 0.75, 0.15)
        mw, mh = min(0.55, w * 0.6), 0.33
        mx = rng.uniform(0.05, w - mw - 0.05)
        tx.paint_monitor(c, mx, top - mh - 0.12, mw, mh, screen)
        c.rect(mx + mw / 2 - 0.02, top - 0.12, 0.04, 0.12, 0.1)  # stand
        c.rect(mx + mw / 2 - 0.1, top - 0.015, 0.2, 0.015, 0.1)
        for _ in range(rng.integers(1, 4)):  # mugs, boxes, a keyboard
            ow, oh = rng.uniform(0.05, 0.25), rng.uniform(0.02, 0.15)
            c.rect(rng.uniform(0, w - ow), top - oh, ow, oh, rng.uniform(0.05, 0.9))
        if rng.random() < 0.5:  # a small status light
            c.circle(rng.uniform(0.1, w - 0.1), top - 0.01, 0.005, 6.0)

    return paint


def _chair(rng: np.random.Generator) -> Callable[[Canvas], None]:
    tone = rng.uniform(0.04, 0.2)

    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        c.rect(w * 0.15, h * 0.05, w * 0.7, h * 0.45, tone)  # back rest
        c.rect(w * 0.1, h * 0.5, w * 0.8, h * 0.08, tone * 1.3)  # seat
        c.rect(w * 0.47, h * 0.58, w * 0.06, h * 0.3, 0.12)  # post
        for k in range(5):  # wheel base: five small dark wheels
            x = w * (0.1 + 0.2 * k)
            c.line(w / 2, h * 0.88, x, h * 0.95, 0.015, 0.15)
            c.circle(x, h * 0.97, 0.025, 0.05)

    return paint


def _plant(rng: np.random.Generator) -> Callable[[Canvas], None]:
    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        c.rect(w * 0.3, h * 0.75, w * 0.4, h * 0.25, rng.uniform(0.2, 0.6))  # pot
        for _ in range(70):
            x, y = rng.uniform(0.1, 0.9) * w, rng.uniform(0.05, 0.75) * h
            c.line(w / 2, h * 0.75, x, y, 0.006, rng.uniform(0.05, 0.25))
            c.circle(x, y, rng.uniform(0.015, 0.04), rng.uniform(0.08, 0.35))

    return paint


def _tripod_camera(rng: np.random.Generator, ring: float) -> Callable[[Canvas], None]:
    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        c.line(w / 2, 0.12, 0.02, h - 0.01, 0.012, 0.1)
        c.line(w / 2, 0.12, w - 0.02, h - 0.01, 0.012, 0.1)
        c.line(w / 2, 0.12, w / 2, h - 0.01, 0.012, 0.12)
        tx.paint_mocap_camera(c, w / 2, 0.07, ring)

    return paint


def _floor_lamp(rng: np.random.Generator) -> Callable[[Canvas], None]:
    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        c.rect(w / 2 - 0.012, 0.2, 0.024, h - 0.22, 0.2)
        c.rect(w / 2 - 0.12, h - 0.03, 0.24, 0.03, 0.15)
        c.polygon([(w * 0.15, 0.22), (w * 0.85, 0.22), (w * 0.7, 0.02), (w * 0.3, 0.02)], rng.uniform(3.0, 7.0))

    return paint


def _cabinet(rng: np.random.Generator) -> Callable[[Canvas], None]:
    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        c.rect_noise(0, 0, w, h, rng.uniform(0.2, 0.7), 0.05, 0.3)
        n = int(rng.integers(2, 5))
        for i in range(n):
            c.frame(0.02, 0.02 + i * (h - 0.04) / n, w - 0.04, (h - 0.04) / n - 0.01, 0.008, 0.1)
            c.rect(w / 2 - 0.05, 0.05 + i * (h - 0.04) / n, 0.1, 0.015, 0.8)
        if rng.random() < 0.5:  # boxes, a printer on top
            c.rect(0.05, 0.0, w * 0.5, 0.02, 0.05)

    return paint


def _spare_parts_rack(rng: np.random.Generator) -> Callable[[Canvas], None]:
    """Shelves of batteries, propellers and other small dark things of drone size."""

    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        for i in range(4):
            y = 0.05 + i * (h - 0.1) / 4
            c.rect(0, y + (h - 0.1) / 4 - 0.02, w, 0.02, 0.5)
            x = 0.03
            while x < w - 0.1:
                kind = rng.random()
                if kind < 0.4:  # a small dark quad frame
                    cx, cy = x + 0.05, y + (h - 0.1) / 4 - 0.04
                    c.line(cx - 0.045, cy - 0.015, cx + 0.045, cy + 0.015, 0.006, 0.08)
                    c.line(cx - 0.045, cy + 0.015, cx + 0.045, cy - 0.015, 0.006, 0.08)
                    c.rect(cx - 0.015, cy - 0.008, 0.03, 0.016, 0.25)
                    for sx in (-0.045, 0.045):
                        c.circle(cx + sx, cy, 0.006, 0.7)
                    x += 0.13
                elif kind < 0.7:
                    c.rect(x, y + (h - 0.1) / 4 - 0.05, 0.03, 0.03, rng.uniform(0.1, 0.5))
                    x += 0.05
                elif kind < 0.8:  # a charger with a bright indicator
                    c.rect(x, y + (h - 0.1) / 4 - 0.06, 0.06, 0.04, 0.1)
                    c.circle(x + 0.045, y + (h - 0.1) / 4 - 0.045, 0.004, rng.uniform(3.0, 8.0))
                    x += 0.08
                else:
                    x += rng.uniform(0.03, 0.15)

    return paint


def _boxes(rng: np.random.Generator) -> Callable[[Canvas], None]:
    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        y = h
        while y > 0.15:
            bh = rng.uniform(0.15, 0.4)
            bw = rng.uniform(0.5, 1.0) * w
            x = rng.uniform(0, w - bw)
            c.rect_noise(x, y - bh, bw, bh, rng.uniform(0.3, 0.6), 0.1, 0.2)
            c.rect(x + bw * 0.2, y - bh * 0.6, bw * 0.3, bh * 0.2, 0.9)  # label
            c.rect(x, y - bh * 0.55, bw, 0.02, 0.2)  # tape
            y -= bh

    return paint


def _pillar(rng: np.random.Generator) -> Callable[[Canvas], None]:
    def paint(c: Canvas) -> None:
        w, h = c.width_m, c.height_m
        c.rect_noise(0, 0, w, h, rng.uniform(0.35, 0.6), 0.08, 0.3)
        for i in range(int(h / 0.4)):
            c.rect(0, i * 0.4, w, 0.2, 0.08 if i % 2 else 0.9, alpha=0.6 if h - i * 0.4 < 1.2 else 0.0)
        c.rect(w * 0.3, 1.2, w * 0.4, 0.3, 0.15)  # fire extinguisher sign / box

    return paint


# --- Rooms -----------------------------------------------------------------------------------------------------


def _mocap_lab(rng: np.random.Generator) -> _RoomPlan:
    """A 10 x 8 m flight arena: dark curtains behind safety nets, grey floor mats, a camera truss."""
    sx, sy, sz = 10.0, 8.0, 4.0
    lamps = [(x, y) for x in (-3.0, 0.0, 3.0) for y in (-2.0, 2.0)]

    def floor(c: Canvas) -> None:
        tile = 0.62
        for i in range(int(sx / tile) + 1):
            for j in range(int(sy / tile) + 1):
                c.rect(i * tile, j * tile, tile, tile, rng.uniform(0.22, 0.4))
        for i in range(int(sx / tile) + 1):  # interlocking seams
            c.rect(i * tile - 0.004, 0, 0.008, sy, 0.12)
        for j in range(int(sy / tile) + 1):
            c.rect(0, j * tile - 0.004, sx, 0.008, 0.12)
        c.grain(0.08)
        c.modulate(0.25, 1.5)
        for _ in range(6):  # tape marks
            x, y = rng.uniform(0.5, sx - 1.5), rng.uniform(0.5, sy - 1.5)
            c.rect(x, y, rng.uniform(0.3, 1.2), 0.05, rng.uniform(0.8, 1.1))
        for _ in range(10):  # dropped screws, props, battery, cable
            c.circle(rng.uniform(0, sx), rng.uniform(0, sy), rng.uniform(0.01, 0.04), rng.uniform(0.02, 0.1))
        for x, y in lamps:  # specular pools of the ceiling lights
            c.glow(x + sx / 2, y + sy / 2, 0.35, 0.9)

    def ceiling(c: Canvas) -> None:
        c.rect_noise(0, 0, sx, sy, 0.18, 0.2, 0.8)
        for x in np.arange(0.5, sx, 1.5):
            c.rect(x, 0, 0.1, sy, 0.07)
        for x, y in lamps:
            c.rect(x + sx / 2 - 0.6, y + sy / 2 - 0.3, 1.2, 0.6, rng.uniform(9.0, 13.0))
        for _ in range(8):
            c.circle(rng.uniform(0, sx), rng.uniform(0, sy), 0.05, 0.05)

    def wall(width: float, has_door: bool, has_desk_wall: bool) -> Callable[[Canvas], None]:
        def paint(c: Canvas) -> None:
            # Curtains: dark folds.
            folds = np.sin(np.linspace(0, width / 0.16 * 2 * np.pi, c.shape[1], dtype=np.float32))
            c.image[:] = 0.07 * (1 + 0.35 * folds)[None, :]
            c.grain(0.1)
            c.modulate(0.3, 0.8)
            if has_desk_wall:
                c.rect_noise(0, 0.5, width * 0.45, sz - 0.5, 0.55, 0.12, 0.5)
                tx.paint_whiteboard(c, 0.4, 1.3, 1.6, 1.0)
                tx.paint_poster(c, 2.4, 1.4, 0.6, 0.85)
                tx.paint_bookshelf(c, 3.2, sz - 2.0, 0.9, 2.0, 5)
                tx.paint_socket(c, 0.3, sz - 0.4)
            if has_door:
                tx.paint_door(c, width * 0.7, sz, 1.0, 0.5)
                c.rect(width * 0.7 + 0.25, sz - 2.3, 0.4, 0.15, 4.0)  # green exit sign
            # Safety net in front of everything below the truss: thin, sagging, unevenly lit.
            net = 0.045
            sag = 0.02 * np.sin(np.linspace(0, 7, int(width / net) + 1))
            for i, x in enumerate(np.arange(0, width, net)):
                c.line(x, 0.35, x + sag[i], sz, 0.003, rng.uniform(0.25, 0.45))
            for y in np.arange(0.35, sz, net):
                c.line(0, y, width, y + rng.uniform(-0.01, 0.01), 0.003, rng.uniform(0.25, 0.45))
            c.modulate(0.25, 0.6)
            # Camera truss with motion-capture cameras and their strobe rings.
            c.rect(0, 0.18, width, 0.06, 0.35)
            c.rect(0, 0.3, width, 0.03, 0.3)
            for x in np.arange(0.8, width - 0.4, 1.6):
                tx.paint_mocap_camera(c, x + rng.uniform(-0.2, 0.2), 0.45, rng.uniform(1.2, 2.2))
            for _ in range(3):  # cable runs
                y = rng.uniform(0.6, 1.2)
                c.line(0, y, width, y + rng.uniform(-0.3, 0.3), 0.015, 0.04)

        return paint

    billboards = [
        _billboard([-sx / 2 + 0.7, -1.5, 0.65], 1.2, 1.3, _desk_with_monitor(rng, 2.5), rng),
        _billboard([-sx / 2 + 0.7, 0.2, 0.65], 1.2, 1.3, _desk_with_monitor(rng, 1.8), rng),
        _billboard([-sx / 2 + 1.3, -0.7, 0.5], 0.55, 1.0, _chair(rng), rng),
        _billboard([-sx / 2 + 0.4, 2.3, 0.7], 1.0, 1.4, _spare_parts_rack(rng), rng),
        _billboard([sx / 2 - 0.6, -sy / 2 + 0.6, 0.9], 0.6, 1.8, _tripod_camera(rng, 2.0), rng),
        _billboard([sx / 2 - 0.6, sy / 2 - 0.6, 0.9], 0.6, 1.8, _tripod_camera(rng, 1.6), rng),
        _billboard([2.0, sy / 2 - 0.5, 0.4], 1.0, 0.8, _boxes(rng), rng),
        _billboard([-2.5, -sy / 2 + 0.5, 0.6], 0.8, 1.2, _cabinet(rng), rng),
    ]
    return _RoomPlan(
        size=(sx, sy, sz),
        px_per_m=90.0,
        ambient=0.75,
        flight_margin_m=1.3,
        flight_height=(0.3, 2.0),
        floor=floor,
        ceiling=ceiling,
        walls={
            "west": wall(sy, False, True),
            "east": wall(sy, True, False),
            "south": wall(sx, False, False),
            "north": wall(sx, False, False),
        },
        billboards=billboards,
    )


def _office(rng: np.random.Generator) -> _RoomPlan:
    """A 7 x 6 m office: white walls, bright windows, desks and screens, shelves, carpet."""
    sx, sy, sz = 7.0, 6.0, 2.8
    panels = [(x, y) for x in (-2.0, 0.0, 2.0) for y in (-1.5, 1.5)]

    def floor(c: Canvas) -> None:
        tile = 0.5
        for i in range(int(sx / tile) + 1):
            for j in range(int(sy / tile) + 1):
                c.rect_noise(i * tile, j * tile, tile, tile, rng.uniform(0.12, 0.22), 0.3, 0.05)
        c.grain(0.25)
        c.modulate(0.2, 1.0)
        for x, y in panels:
            c.glow(x + sx / 2, y + sy / 2, 0.5, 0.25)

    def ceiling(c: Canvas) -> None:
        c.image[:] = 0.75
        tile = 0.6
        for x in np.arange(0, sx, tile):
            c.rect(x, 0, 0.015, sy, 0.45)
        for y in np.arange(0, sy, tile):
            c.rect(0, y, sx, 0.015, 0.45)
        for x, y in panels:
            c.rect(x + sx / 2 - 0.6, y + sy / 2 - 0.3, 1.2, 0.6, rng.uniform(8.0, 12.0))
            c.frame(x + sx / 2 - 0.6, y + sy / 2 - 0.3, 1.2, 0.6, 0.03, 0.6)
        for _ in range(6):  # smoke detectors, sprinklers
            c.circle(rng.uniform(0.3, sx - 0.3), rng.uniform(0.3, sy - 0.3), 0.05, rng.uniform(0.3, 0.9))
        c.modulate(0.1, 1.0)

    def wall(width: float, kind: str) -> Callable[[Canvas], None]:
        def paint(c: Canvas) -> None:
            c.rect_noise(0, 0, width, sz, rng.uniform(0.65, 0.8), 0.06, 0.6)
            c.vertical_gradient(1.05, 0.85)
            c.rect(0, sz - 0.1, width, 0.1, 0.3)  # skirting board
            if kind == "windows":
                for x in np.arange(0.5, width - 1.4, 1.8):
                    tx.paint_window(c, x, 0.7, 1.4, 1.5, rng.uniform(4.0, 9.0), rng.random() < 0.6)
                    c.rect(x - 0.1, sz - 0.7, 1.6, 0.45, 0.55)  # radiator
                    for k in range(12):
                        c.rect(x + k * 0.12, sz - 0.68, 0.02, 0.41, 0.35)
            elif kind == "shelves":
                tx.paint_bookshelf(c, 0.3, sz - 2.1, 1.8, 2.0, 6)
                tx.paint_bookshelf(c, 2.2, sz - 2.1, 1.2, 2.0, 6)
                tx.paint_whiteboard(c, 3.8, 0.9, 1.8, 1.1)
            elif kind == "door":
                tx.paint_door(c, 0.6, sz, 0.95, 0.6)
                tx.paint_poster(c, 2.0, 0.8, 0.7, 1.0)
                tx.paint_poster(c, 3.0, 1.0, 0.5, 0.7)
                c.circle(4.5, 0.6, 0.15, 0.9)  # clock
                c.ring(4.5, 0.6, 0.15, 0.02, 0.1)
                c.line(4.5, 0.6, 4.55, 0.5, 0.01, 0.05)
            else:
                tx.paint_poster(c, 0.8, 0.8, 1.0, 0.7)
                tx.paint_bookshelf(c, 2.2, sz - 1.2, 1.6, 1.1, 3)
                for k in range(3):
                    tx.paint_poster(c, 4.0 + 0.6 * k, 1.0, 0.4, 0.5)
            for _ in range(4):
                tx.paint_socket(c, rng.uniform(0.1, width - 0.2), sz - rng.uniform(0.3, 1.3))

        return paint

    billboards = []
    for k, x in enumerate((-2.4, -0.9, 0.6, 2.1)):
        desk = _desk_with_monitor(rng, rng.uniform(1.5, 3.0))
        billboards.append(_billboard([x, -sy / 2 + 0.6, 0.65], 1.3, 1.3, desk, rng))
        if k % 2 == 0:
            billboards.append(_billboard([x + 0.3, -sy / 2 + 1.2, 0.5], 0.55, 1.0, _chair(rng), rng))
    billboards += [
        _billboard([sx / 2 - 0.5, sy / 2 - 0.5, 0.5], 0.6, 1.0, _plant(rng), rng),
        _billboard([-sx / 2 + 0.5, sy / 2 - 0.5, 0.8], 0.5, 1.6, _floor_lamp(rng), rng),
        _billboard([sx / 2 - 0.5, -0.5, 0.55], 0.7, 1.1, _cabinet(rng), rng),
        _billboard([-sx / 2 + 0.5, -0.6, 0.45], 0.6, 0.9, _plant(rng), rng),
    ]
    return _RoomPlan(
        size=(sx, sy, sz),
        px_per_m=110.0,
        ambient=0.95,
        flight_margin_m=1.2,
        flight_height=(0.3, 1.9),
        floor=floor,
        ceiling=ceiling,
        walls={
            "west": wall(sy, "door"),
            "east": wall(sy, "shelves"),
            "south": wall(sx, "windows"),
            "north": wall(sx, "posters"),
        },
        billboards=billboards,
    )


def _warehouse(rng: np.random.Generator) -> _RoomPlan:
    """A 16 x 10 m hall: high-bay lamps, pallet racks full of boxes, roll-up doors, concrete floor."""
    sx, sy, sz = 16.0, 10.0, 6.0
    lamps = [(x, y) for x in (-6.0, -2.0, 2.0, 6.0) for y in (-2.5, 2.5)]

    def floor(c: Canvas) -> None:
        c.image[:] = 0.4
        c.grain(0.12)
        c.modulate(0.35, 2.0, octaves=5)
        for y in (1.5, sy - 1.5):  # painted lanes
            c.rect(0.5, y, sx - 1.0, 0.1, 0.95)
        for x in np.arange(1.0, sx, 2.0):
            c.rect(x, sy / 2 - 0.02, 1.0, 0.04, 0.85)
        for _ in range(15):  # stains, oil spots
            c.circle(rng.uniform(0, sx), rng.uniform(0, sy), rng.uniform(0.1, 0.5), rng.uniform(0.15, 0.3))
        for _ in range(20):
            c.circle(rng.uniform(0, sx), rng.uniform(0, sy), rng.uniform(0.01, 0.03), 0.05)
        for x, y in lamps:
            c.glow(x + sx / 2, y + sy / 2, 0.6, 1.2)

    def ceiling(c: Canvas) -> None:
        c.rect_noise(0, 0, sx, sy, 0.2, 0.3, 1.0)
        for x in np.arange(0, sx, 2.0):
            c.rect(x, 0, 0.2, sy, 0.1)
        for y in np.arange(0, sy, 1.0):
            c.rect(0, y, sx, 0.05, 0.3)
        for x, y in lamps:
            c.circle(x + sx / 2, y + sy / 2, 0.3, rng.uniform(10.0, 15.0))
            c.ring(x + sx / 2, y + sy / 2, 0.35, 0.05, 0.15)

    def wall(width: float, kind: str) -> Callable[[Canvas], None]:
        def paint(c: Canvas) -> None:
            c.rect_noise(0, 0, width, sz, 0.45, 0.15, 1.0)
            for x in np.arange(0, width, 0.9):  # corrugated panels
                c.rect(x, 0, 0.03, sz, 0.3)
            c.rect(0, sz - 1.2, width, 1.2, 0.3)  # concrete plinth
            if kind == "racks":
                for x in np.arange(0.3, width - 2.6, 2.9):
                    for level in range(4):
                        y = sz - 0.15 - level * 1.3
                        c.rect(x, y - 0.1, 2.7, 0.1, 0.55)  # beam
                        bx = x + 0.05
                        while bx < x + 2.55:
                            bw = rng.uniform(0.3, 0.8)
                            bh = rng.uniform(0.4, 1.1)
                            if rng.random() < 0.85:
                                tone = rng.uniform(0.3, 0.65)
                                c.rect_noise(bx, y - 0.1 - bh, min(bw, x + 2.65 - bx), bh, tone, 0.1, 0.2)
                                c.rect(bx + 0.05, y - 0.1 - bh * 0.6, 0.12, 0.08, 0.95)
                            bx += bw + 0.02
                    c.rect(x, 0.8, 0.08, sz - 0.8, 0.25)
                    c.rect(x + 2.62, 0.8, 0.08, sz - 0.8, 0.25)
            elif kind == "doors":
                for x in np.arange(1.0, width - 3.5, 5.0):
                    c.rect(x, sz - 4.0, 3.5, 4.0, 0.55)
                    for y in np.arange(sz - 4.0, sz, 0.12):
                        c.rect(x, y, 3.5, 0.02, 0.35)
                    c.rect(x + 1.5, sz - 4.6, 0.5, 0.2, 5.0)  # warning light
                tx.paint_door(c, width - 2.0, sz, 1.0, 0.6)
            else:
                for x in np.arange(1.0, width - 1.0, 2.5):
                    tx.paint_window(c, x, 0.6, 1.6, 0.8, rng.uniform(5.0, 9.0), False)
                tx.paint_whiteboard(c, 2.0, sz - 2.5, 1.5, 1.0)
                tx.paint_poster(c, 5.0, sz - 2.4, 0.6, 0.8)
            c.modulate(0.2, 1.5)

        return paint

    billboards = [
        _billboard([-4.0, -3.5, 1.0], 1.2, 2.0, _pillar(rng), rng),
        _billboard([4.0, -3.5, 1.0], 1.2, 2.0, _pillar(rng), rng),
        _billboard([-4.0, 3.5, 1.0], 1.2, 2.0, _pillar(rng), rng),
        _billboard([4.0, 3.5, 1.0], 1.2, 2.0, _pillar(rng), rng),
        _billboard([-7.0, 0.0, 0.5], 1.2, 1.0, _boxes(rng), rng),
        _billboard([7.0, 1.0, 0.6], 1.0, 1.2, _boxes(rng), rng),
        _billboard([0.0, -4.4, 0.65], 1.3, 1.3, _desk_with_monitor(rng, 2.2), rng),
        _billboard([1.0, 4.4, 0.7], 1.0, 1.4, _spare_parts_rack(rng), rng),
    ]
    return _RoomPlan(
        size=(sx, sy, sz),
        px_per_m=70.0,
        ambient=0.7,
        flight_margin_m=2.0,
        flight_height=(0.3, 2.2),
        floor=floor,
        ceiling=ceiling,
        walls={"west": wall(sy, "doors"), "east": wall(sy, "windows"), "south": wall(sx, "racks"),
               "north": wall(sx, "racks")},
        billboards=billboards,
    )


_BUILDERS: dict[str, tuple[str, Callable[[np.random.Generator], _RoomPlan]]] = {
    "mocap-lab": ("10x8 m flight arena: curtains behind safety nets, floor mats, camera truss", _mocap_lab),
    "office": ("7x6 m office: white walls, bright windows, desks with screens, shelves", _office),
    "warehouse": ("16x10 m hall: high-bay lamps, pallet racks, roll-up doors, concrete", _warehouse),
}


def environment_names() -> list[str]:
    """Names of the simulated environments, in a stable order."""
    return list(_BUILDERS)


def environment_description(name: str) -> str:
    """One-line description of a simulated environment."""
    if name not in _BUILDERS:
        raise ConfigError(f"unknown environment {name!r}; choose from {', '.join(_BUILDERS)}")
    return _BUILDERS[name][0]


@lru_cache(maxsize=4)
def get_environment(name: str) -> Environment:
    """Build (once per process) the named environment.

    Raises:
        ConfigError: the name is unknown.
    """
    if name not in _BUILDERS:
        raise ConfigError(f"unknown environment {name!r}; choose from {', '.join(_BUILDERS)}")
    description, builder = _BUILDERS[name]
    # The room's own seed comes from its name: the same room in every sequence and every process.
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    return _assemble(name, description, builder(rng), rng)
