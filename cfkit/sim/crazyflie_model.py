"""A Crazyflie 2.1 as the camera sees it: convex parts in the body frame (x forward, y left, z up), metres.

Sizes follow the real drone: 92 mm motor-to-motor diagonal, 45 mm propellers, a black PCB with the
battery on top, white plastic motor mounts, four LEDs at the arm ends and a motion-capture marker deck.
The body origin, which is the motion-capture rigid-body origin and so the label point, is the centre of
the drone's silhouette (where one puts the rigid-body origin in the mocap software, a few mm above the
PCB); parts are laid out relative to the PCB and then shifted by `PCB_Z_M`. The model is symmetric about the
vertical axis, so the label point is the visual centre of the drone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ARM_M = 0.0325  # motor position along body x and y (92 mm diagonal / 2 / sqrt 2)
PROP_RADIUS_M = 0.0225
PROP_HEIGHT_M = 0.016
LED_RADIUS_M = 0.0018
# Front-left, front-right, back-left, back-right, matching cfkit.leds.LED_NAMES.
LED_POSITIONS = np.array(
    [[ARM_M - 0.005, ARM_M - 0.005, 0.002], [ARM_M - 0.005, -ARM_M + 0.005, 0.002],
     [-ARM_M + 0.005, ARM_M - 0.005, 0.002], [-ARM_M + 0.005, -ARM_M + 0.005, 0.002]]
)
# Relative brightness of the LED colours on a monochrome HM01B0 (silicon is most sensitive in the red).
# Front positions hold a red and a green LED, back ones a blue one.
LED_EMISSION = np.array([1.0, 1.0, 0.75, 0.75])
MOTORS = np.array([[ARM_M, ARM_M], [ARM_M, -ARM_M], [-ARM_M, ARM_M], [-ARM_M, -ARM_M]])


@dataclass(frozen=True)
class Part:
    """A convex piece drawn as the filled hull of its projected points.

    Attributes:
        name: for debugging.
        points: `(n, 3)` body-frame points, m.
        albedo: reflectance in [0, 1].
        kind: `opaque`, `prop` (spinning blur disk) or `led` (index into LED_POSITIONS in `led`).
        led: LED index for `kind == "led"`, else -1.
    """

    name: str
    points: np.ndarray
    albedo: float
    kind: str = "opaque"
    led: int = -1


def _box(centre, size) -> np.ndarray:
    c = np.asarray(centre, dtype=float)
    h = np.asarray(size, dtype=float) / 2
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return c + signs * h


def _cylinder(centre_xy, z0, z1, radius, n=10) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a) * radius + centre_xy[0], np.sin(a) * radius + centre_xy[1]], axis=1)
    return np.concatenate([np.column_stack([ring, np.full(n, z0)]), np.column_stack([ring, np.full(n, z1)])])


def _disk(centre_xy, z, radius, n=20) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([np.cos(a) * radius + centre_xy[0], np.sin(a) * radius + centre_xy[1], np.full(n, z)])


def _sphere(centre, radius, n=8) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c = np.asarray(centre, dtype=float)
    rings = [c + radius * np.column_stack([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.full(n, np.sin(e))])
             for e in (-0.9, 0.0, 0.9)]
    return np.concatenate([*rings, c[None] + np.array([[0, 0, radius], [0, 0, -radius]])])


def _arm(motor_xy) -> np.ndarray:
    direction = np.asarray(motor_xy, dtype=float) / np.linalg.norm(motor_xy)
    side = np.array([-direction[1], direction[0]]) * 0.0025
    start, end = direction * 0.012, np.asarray(motor_xy, dtype=float)
    corners = [start + side, start - side, end - side, end + side]
    return np.array([[x, y, z] for x, y in corners for z in (-0.0008, 0.0008)])


def _parts_on_pcb() -> tuple[Part, ...]:
    """The parts of a flying Crazyflie 2.1 with motion-capture markers, the PCB centre as origin."""
    parts: list[Part] = []
    for k, motor in enumerate(MOTORS):
        parts.append(Part(f"arm{k}", _arm(motor), 0.06))
        parts.append(Part(f"mount{k}", _cylinder(motor, -0.011, 0.004, 0.0052), 0.78))
        parts.append(Part(f"motor{k}", _cylinder(motor, 0.004, 0.013, 0.0036), 0.22))
        parts.append(Part(f"prop{k}", _disk(motor, PROP_HEIGHT_M, PROP_RADIUS_M), 0.1, kind="prop"))
    for k, led in enumerate(LED_POSITIONS):
        parts.append(Part(f"led{k}", _sphere(led, LED_RADIUS_M, 6), 0.5, kind="led", led=k))
    parts.append(Part("pcb", _box([0, 0, 0], [0.033, 0.033, 0.0016]), 0.06))
    parts.append(Part("battery", _box([0, 0, 0.0058], [0.028, 0.018, 0.0084]), 0.38))
    parts.append(Part("header_l", _box([0, 0.0135, 0.0065], [0.026, 0.0026, 0.0095]), 0.12))
    parts.append(Part("header_r", _box([0, -0.0135, 0.0065], [0.026, 0.0026, 0.0095]), 0.12))
    parts.append(Part("marker_deck", _box([0, 0, 0.0125], [0.03, 0.03, 0.0016]), 0.1))
    for k, (x, y) in enumerate([(0.012, 0.012), (-0.012, 0.012), (-0.012, -0.012), (0.012, -0.012)]):
        parts.append(Part(f"post{k}", _cylinder([x, y], 0.013, 0.022, 0.0012, 6), 0.2))
        parts.append(Part(f"marker{k}", _sphere([x, y, 0.0245], 0.0032), 0.85))
    return tuple(parts)


# Height of the PCB centre in the body frame. The body origin is the drone's visual centre: the centroid
# of its rendered silhouette, averaged over views from 35 degrees below to 35 degrees above, lies there
# (measured with the renderer's coverage image; tests/sim/test_renderer.py checks it).
PCB_Z_M = -0.0064
_PCB_OFFSET = np.array([0.0, 0.0, PCB_Z_M])
PARTS = tuple(Part(p.name, p.points + _PCB_OFFSET, p.albedo, p.kind, p.led) for p in _parts_on_pcb())
LED_POSITIONS_BODY = LED_POSITIONS + _PCB_OFFSET
PROP_HEIGHT_BODY_M = PROP_HEIGHT_M + PCB_Z_M
