"""Renders what the observer's AI-deck sees: the room, its objects and the target Crazyflie.

Everything is drawn into an undistorted pinhole canvas slightly larger than the image (room faces by
homography, objects as billboards, drones as convex parts, all with OpenCV's C loops), then one remap
applies the lens distortion, so a 3D point lands exactly where `CameraCalibration.project` puts it.
Light effects of the lens and sensor (LED glow and bloom, motion blur, defocus) are added on top and the
`Sensor` turns radiance into an 8-bit frame. A lit LED also lights its own drone's parts, and the rooms' point
lights (status lights, glints, strobes) are drawn with the same glow, so a bright dot does not mean "drone".

Over 400 lines: one `Renderer` whose passes share its canvas, caches and lock; apart, they would pass that around.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import cv2
import numpy as np

from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.sim import crazyflie_model as cf
from cfkit.sim.environments import Environment

_NEAR_M = 0.02
_PROP_ALPHA = 0.3
# A lit LED is an unresolved point source: its glow's peak (a white wall is 1.0) falls like 1/d^2, here 1.2 at
# 0.5 m seen from straight above (unclipped at normal exposure, clipped at bright). Below _LED_RESOLVED_M the
# 3.6 mm LED's image grows wider than the lens's blur spot (0.66 px / d at 184 px focal length against a ~2.4 px
# spot), its surface brightness no longer rises and the peak stops growing.
_LED_PEAK_05 = 1.2
_LED_RESOLVED_M = 0.3
# Light of a lit LED on the drone's own parts: extra radiance = albedo * _SELF_LIGHT / d^2 (d from the LED to the
# part's nearest point, at least _SELF_LIGHT_MIN_M), at most _SELF_LIGHT_MAX per unit albedo: a white motor mount
# 9 mm from its LED gets that most and outshines a white wall, the black arms and PCB edge barely brighten.
_SELF_LIGHT = 1.5e-4
_SELF_LIGHT_MIN_M = 0.006
_SELF_LIGHT_MAX = 1.5
_FAINTEST = 0.08
_WASHOUT = 1.0  # background radiance at which a light's glow keeps half its contrast
_DEFOCUS_PX_DIOPTRE = 0.45  # blur sigma per dioptre of defocus (fixed-focus lens focused at 1 m)


@dataclass(frozen=True)
class TargetView:
    """A drone to draw.

    Attributes:
        T_world_body: its pose.
        leds: on/off of the four LED positions (front-left, front-right, back-left, back-right).
        velocity_world: its velocity, m/s (motion blur).
    """

    T_world_body: Transform
    leds: tuple[bool, bool, bool, bool] = (False, False, False, False)
    velocity_world: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class CameraMotion:
    """Motion of the camera during the exposure, for motion blur.

    Attributes:
        velocity_world: m/s.
        angular_velocity_world: rad/s.
    """

    velocity_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity_world: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class RenderResult:
    """Radiance image and, when asked for, the coverage of the targets (1 where a drone hides the room)."""

    radiance: np.ndarray
    coverage: np.ndarray | None = None


def _line_kernel(dx: float, dy: float) -> np.ndarray:
    """Normalised box kernel along the blur vector `(dx, dy)` px."""
    length = float(np.hypot(dx, dy))
    half = int(np.ceil(length / 2)) + 1
    size = 2 * half + 1
    kernel = np.zeros((size, size), np.float32)
    steps = max(2, int(np.ceil(length * 3)))
    for t in np.linspace(-0.5, 0.5, steps):
        x, y = half + t * dx, half + t * dy
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        kernel[y0, x0] += (1 - fx) * (1 - fy)
        kernel[y0, x0 + 1] += fx * (1 - fy)
        kernel[y0 + 1, x0] += (1 - fx) * fy
        kernel[y0 + 1, x0 + 1] += fx * fy
    return kernel / kernel.sum()


_BAND_PX = 64


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _polygon_x_range(uv: np.ndarray, y0: float, y1: float) -> tuple[float, float] | None:
    """Horizontal extent of a convex polygon within the band `y0 <= y <= y1` (None if it misses it)."""
    xs = []
    n = len(uv)
    for i in range(n):
        (ax, ay), (bx, by) = uv[i], uv[(i + 1) % n]
        if y0 <= ay <= y1:
            xs.append(ax)
        for yb in (y0, y1):
            if (ay - yb) * (by - yb) < 0:
                xs.append(ax + (yb - ay) / (by - ay) * (bx - ax))
    if not xs:
        return None
    return min(xs), max(xs)


def _clip_polygon_near(points_cam: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a 3D polygon to `z >= near`."""
    out = []
    n = len(points_cam)
    for i in range(n):
        a, b = points_cam[i], points_cam[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


def led_emission(elevation: float) -> float:
    """Relative intensity of a Crazyflie LED seen at `elevation` (rad) above the PCB plane.

    The LEDs sit on top of the PCB facing up: full from above, under a third from the side, hidden by the PCB's
    edge from 10 degrees below the plane on.
    """
    e = np.rad2deg(elevation)
    if e >= 0.0:
        return 0.3 + 0.7 * float(np.sin(elevation))
    return 0.3 * _clamp(1.0 + e / 10.0, 0.0, 1.0)


def point_source_peak(intensity: np.ndarray | float, distance_m: np.ndarray | float) -> np.ndarray:
    """Glow peak radiance of an unresolved light of `intensity` (peak at 1 m): 1/d^2, flat below _LED_RESOLVED_M."""
    return np.asarray(intensity, dtype=np.float64) / np.maximum(distance_m, _LED_RESOLVED_M) ** 2


_GLOW_HALF = 7
_GLOW_STEPS = 4  # sub-pixel positions per pixel of the precomputed glows


def _glow_table() -> np.ndarray:
    """Unit glows (centre value 1 at zero offset) for each quarter-pixel offset: `[dy, dx, y, x]`."""
    yy, xx = np.mgrid[-_GLOW_HALF:_GLOW_HALF + 1, -_GLOW_HALF:_GLOW_HALF + 1].astype(np.float32)
    offsets = (np.arange(_GLOW_STEPS) / _GLOW_STEPS - 0.5 + 0.5 / _GLOW_STEPS).astype(np.float32)
    table = np.empty((_GLOW_STEPS, _GLOW_STEPS, *yy.shape), np.float32)
    for i, fy in enumerate(offsets):
        for j, fx in enumerate(offsets):
            r2 = (xx - fx) ** 2 + (yy - fy) ** 2
            table[i, j] = (np.exp(-r2 / (2 * 1.0**2)) + 0.3 * np.exp(-r2 / (2 * 2.2**2))) / 1.3
    return table


_GLOW_TABLE = _glow_table()


def _background(image: np.ndarray, u: float, v: float) -> float:
    """Brightest radiance within 2 px of pixel position `(u, v)` (0 outside the image)."""
    h, w = image.shape
    cu, cv = round(u), round(v)
    if 0 <= cu < w and 0 <= cv < h:
        return float(image[max(0, cv - 2):cv + 3, max(0, cu - 2):cu + 3].max())
    return 0.0


def _add_glow(image: np.ndarray, uv: np.ndarray, peaks: np.ndarray,
              backgrounds: np.ndarray | list[float] | None = None) -> None:
    """Add point lights at pixel positions `uv` with glow peaks `peaks` (radiance at the centre).

    Each is a core the size of the lens's blur spot plus the HM01B0's bloom around it (the lens's veiling
    glare), so a light shows as a blob a few pixels across. It is washed out against a bright background
    (`backgrounds`: radiance of what is behind each, None: what the image holds there): its contrast is divided
    by 1 + background / _WASHOUT, standing in for the glare and the sensor's compression near saturation that a
    linear model lacks.
    """
    h, w = image.shape
    half = _GLOW_HALF
    if backgrounds is None:
        backgrounds = [None] * len(uv)
    for (u, v), peak, background in zip(uv, peaks, backgrounds, strict=True):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        cu, cv = round(u), round(v)
        x0, y0 = cu - half, cv - half
        ix0, iy0 = max(0, x0), max(0, y0)
        ix1, iy1 = min(w, x0 + 2 * half + 1), min(h, y0 + 2 * half + 1)
        if ix1 <= ix0 or iy1 <= iy0:
            continue
        if background is None:
            background = _background(image, u, v)
        i = min(int((v - cv + 0.5) * _GLOW_STEPS), _GLOW_STEPS - 1)
        j = min(int((u - cu + 0.5) * _GLOW_STEPS), _GLOW_STEPS - 1)
        spot = _GLOW_TABLE[i, j, iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
        image[iy0:iy1, ix0:ix1] += spot * np.float32(peak / (1.0 + background / _WASHOUT))


class Renderer:
    """Draws radiance images of an environment through a calibrated camera.

    Args:
        environment: the room.
        calibration: the observer camera.
    """

    def __init__(self, environment: Environment, calibration: CameraCalibration):
        self.environment = environment
        self.calibration = calibration
        rays = calibration.pixel_rays
        fx, fy = calibration.fx, calibration.fy
        # Canvas: the pinhole image that covers every ray of the distorted image, with a 2 px margin.
        u_und = fx * rays[..., 0] + calibration.cx
        v_und = fy * rays[..., 1] + calibration.cy
        ox = int(np.ceil(-u_und.min())) + 2
        oy = int(np.ceil(-v_und.min())) + 2
        self.canvas_size = (int(np.ceil(u_und.max())) + ox + 3, int(np.ceil(v_und.max())) + oy + 3)
        self.canvas_K = np.array([[fx, 0, calibration.cx + ox], [0, fy, calibration.cy + oy], [0, 0, 1.0]])
        self._canvas_K_inv = np.linalg.inv(self.canvas_K)
        self._map_x = (u_und + ox).astype(np.float32)
        self._map_y = (v_und + oy).astype(np.float32)
        # Scratch space per thread: `cfkit sim serve` renders for the AI-deck stream and the simulated GAP8 at once.
        self._scratch = threading.local()
        self._parts = cf.PARTS
        self._part_points = np.concatenate([p.points for p in self._parts])
        self._part_slices = np.cumsum([0] + [len(p.points) for p in self._parts])
        self._part_centres = np.array([p.points.mean(axis=0) for p in self._parts])
        self._albedo = np.array([p.albedo for p in self._parts])
        # Self-lighting per part and LED (albedo * this * LED on), from each LED to the part's nearest point.
        # An LED does not light its own lens: a lit LED part is drawn white, its glow added on top.
        nearest = np.array([np.linalg.norm(p.points[:, None] - cf.LED_POSITIONS_BODY[None], axis=2).min(axis=0)
                            for p in self._parts])
        self._self_light = cf.LED_EMISSION * _SELF_LIGHT / np.maximum(nearest, _SELF_LIGHT_MIN_M) ** 2
        self._self_light[[p.kind == "led" for p in self._parts]] = 0.0

    # --- public API -----------------------------------------------------------------------------------------

    def _face_mask(self) -> np.ndarray:
        """This thread's polygon mask of the canvas's size."""
        mask = getattr(self._scratch, "face_mask", None)
        if mask is None:
            mask = self._scratch.face_mask = np.zeros(self.canvas_size[::-1], np.uint8)
        return mask

    def render(
        self,
        T_world_camera: Transform,
        targets: list[TargetView] | tuple[TargetView, ...] = (),
        motion: CameraMotion | None = None,
        exposure_s: float = 0.014,
        background: bool = True,
        with_coverage: bool = False,
        backdrop: np.ndarray | None = None,
    ) -> RenderResult:
        """Render one radiance image.

        Args:
            T_world_camera: camera pose (OpenCV optical frame) in the world.
            targets: drones to draw.
            motion: camera motion during the exposure (None: still).
            exposure_s: exposure time, s (length of motion blur).
            background: draw the room; without it drones float in black (for geometry tests).
            with_coverage: also return the drones' coverage image.
            backdrop: float32 radiance of the undistorted canvas (`canvas_size`) drawn instead of the room, its
                lights and objects (synthetic backgrounds); the lens distortion and the drones' light apply to it.

        Raises:
            ValueError: a backdrop of another shape than the canvas.

        Returns:
            The radiance image (float32, image size) and optionally the coverage.
        """
        T_camera_world = T_world_camera.inverse()
        w, h = self.canvas_size
        if backdrop is not None and backdrop.shape != (h, w):
            raise ValueError(f"a backdrop must be {h}x{w} (the canvas), got {backdrop.shape}")
        canvas = np.zeros((h, w), np.float32) if backdrop is None else backdrop.astype(np.float32, copy=True)
        coverage = np.zeros((h, w), np.float32) if with_coverage else None
        background = background and backdrop is None
        if background:
            self._draw_room(canvas, T_world_camera, T_camera_world)
            self._draw_face_lights(canvas, T_camera_world)
        layers: list[tuple[float, str, object]] = []
        if background:
            for board in self.environment.billboards:
                depth = float(T_camera_world.apply(board.position)[2])
                if depth > _NEAR_M:
                    layers.append((depth, "billboard", board))
        leds = []
        for target in targets:
            T_camera_body = T_camera_world @ target.T_world_body
            depth = float(T_camera_body.translation[2])
            if depth > _NEAR_M:
                layers.append((depth, "target", (target, T_camera_body)))
        for _, kind, item in sorted(layers, key=lambda layer: -layer[0]):
            if kind == "billboard":
                self._draw_billboard(canvas, item, T_world_camera, T_camera_world)
            else:
                target, T_camera_body = item
                leds.extend(self._draw_target(canvas, coverage, target, T_camera_body, T_camera_world, exposure_s))
        image = cv2.remap(canvas, self._map_x, self._map_y, cv2.INTER_LINEAR)
        if leds:
            uv = self.calibration.project(np.array([led[0] for led in leds]))
            _add_glow(image, uv, np.array([led[1] for led in leds]), np.array([led[2] for led in leds]))
        if motion is not None:
            blur = self._camera_blur_px(T_camera_world, motion, exposure_s)
            if np.hypot(*blur) > 0.7:
                image = cv2.filter2D(image, -1, _line_kernel(*blur), borderType=cv2.BORDER_REPLICATE)
        result = RenderResult(image)
        if coverage is not None:
            result.coverage = cv2.remap(coverage, self._map_x, self._map_y, cv2.INTER_LINEAR)
        return result

    # --- room -----------------------------------------------------------------------------------------------

    def _draw_room(self, canvas: np.ndarray, T_world_camera: Transform, T_camera_world: Transform) -> None:
        env = self.environment
        h, w = canvas.shape
        o = T_world_camera.translation
        R = T_world_camera.rotation
        eye = np.eye(3)
        for face in env.faces:
            poly_cam = _clip_polygon_near(T_camera_world.apply(face.corners), _NEAR_M)
            if len(poly_cam) < 3:
                continue
            uv = (poly_cam @ self.canvas_K.T)[:, :2] / poly_cam[:, 2:3]
            if uv[:, 0].max() < 0 or uv[:, 1].max() < 0 or uv[:, 0].min() >= w or uv[:, 1].min() >= h:
                continue
            # Mip level from the pixel footprint at the visible part's centre.
            distance = float(np.linalg.norm(poly_cam.mean(axis=0)))
            footprint_texels = distance / self.canvas_K[0, 0] * env.px_per_m
            level = int(_clamp(np.floor(np.log2(max(footprint_texels, 1e-6)) + 0.5), 0, len(env.atlas_levels) - 1))
            ppm = env.px_per_m / 2**level
            x_off, y_off = face.offsets[level]
            k, a, b = face.axis, face.axis_a, face.axis_b
            depth = face.plane - o[k]
            row_x = (x_off + ppm * face.sign_a * (o[a] - face.ref_a)) * eye[k] + ppm * face.sign_a * depth * eye[a]
            row_y = (y_off + ppm * face.sign_b * (o[b] - face.ref_b)) * eye[k] + ppm * face.sign_b * depth * eye[b]
            H = np.stack([row_x, row_y, eye[k]]) @ R @ self._canvas_K_inv
            atlas = env.atlas_levels[level]
            mask = self._face_mask()
            mask.fill(0)
            cv2.fillConvexPoly(mask, np.round(uv * 16).astype(np.int32), 1, cv2.LINE_8, 4)
            # Warp band by band, each band only as wide as the polygon there: a face's bounding box can be
            # twice its area.
            y_top = int(_clamp(np.floor(uv[:, 1].min()) - 1, 0, h))
            y_bottom = int(_clamp(np.ceil(uv[:, 1].max()) + 2, 0, h))
            for y0 in range(y_top, y_bottom, _BAND_PX):
                y1 = min(y0 + _BAND_PX, y_bottom)
                xs = _polygon_x_range(uv, y0 - 1.0, y1 + 1.0)
                if xs is None:
                    continue
                x0 = int(_clamp(np.floor(xs[0]) - 1, 0, w))
                x1 = int(_clamp(np.ceil(xs[1]) + 2, 0, w))
                if x1 <= x0:
                    continue
                H_band = H @ np.array([[1.0, 0, x0], [0, 1.0, y0], [0, 0, 1.0]])
                patch = cv2.warpPerspective(
                    atlas, H_band, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                    borderMode=cv2.BORDER_REPLICATE,
                )
                np.copyto(canvas[y0:y1, x0:x1], patch, where=mask[y0:y1, x0:x1].view(bool))

    def _draw_billboard(self, canvas, board, T_world_camera: Transform, T_camera_world: Transform) -> None:
        h, w = canvas.shape
        centre = T_camera_world.apply(board.position)
        half_diag = 0.5 * (board.width_m + board.height_m)
        if centre[2] < 0.1 + half_diag * 0.5:
            return
        f = self.canvas_K[0, 0]
        reach = f * half_diag / centre[2]
        cu = f * centre[0] / centre[2] + self.canvas_K[0, 2]
        cv = f * centre[1] / centre[2] + self.canvas_K[1, 2]
        if cu + reach < 0 or cv + reach < 0 or cu - reach >= w or cv - reach >= h:
            return
        view = board.position - T_world_camera.translation
        norm = float(np.hypot(view[0], view[1]))
        if norm < 1e-6:
            return
        right = np.array([view[1] / norm, -view[0] / norm, 0.0])  # view x up, horizontal
        up = np.array([0.0, 0.0, 1.0])
        hw, hh = board.width_m / 2, board.height_m / 2
        corners = np.array([
            board.position - right * hw + up * hh,
            board.position + right * hw + up * hh,
            board.position - right * hw - up * hh,
            board.position + right * hw - up * hh,
        ])
        cam = T_camera_world.apply(corners)
        if cam[:, 2].min() < 0.1:
            return
        uv = (cam @ self.canvas_K.T)[:, :2] / cam[:, 2:3]
        x0 = int(_clamp(np.floor(uv[:, 0].min()), 0, w))
        x1 = int(_clamp(np.ceil(uv[:, 0].max()) + 1, 0, w))
        y0 = int(_clamp(np.floor(uv[:, 1].min()), 0, h))
        y1 = int(_clamp(np.ceil(uv[:, 1].max()) + 1, 0, h))
        if x1 <= x0 or y1 <= y0:
            return
        sh, sw = board.image.shape[:2]
        src = np.float32([[0, 0], [sw, 0], [0, sh]])
        dst = np.float32(uv[:3] - [x0, y0])
        M = cv2.getAffineTransform(src, dst)
        warped = cv2.warpAffine(board.image, M, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=(0.0, 0.0))
        roi = canvas[y0:y1, x0:x1]
        roi *= 1.0 - warped[..., 1]
        roi += warped[..., 0]
        if len(board.lights):
            # The card's lights go where the card's own affine map puts them, at the card's distance.
            sprite_xy = np.column_stack([(board.lights[:, 0] / board.width_m + 0.5) * sw,
                                         (0.5 - board.lights[:, 1] / board.height_m) * sh])
            uv_lights = sprite_xy @ M[:, :2].T + M[:, 2] + [x0, y0]
            self._draw_lights(canvas, uv_lights, np.full(len(uv_lights), np.linalg.norm(centre)),
                              board.lights[:, 2])

    def _draw_face_lights(self, canvas: np.ndarray, T_camera_world: Transform) -> None:
        """Draw the room's point lights (on walls and ceiling) in front of the camera."""
        lights = self.environment.lights
        if not len(lights):
            return
        cam = T_camera_world.apply(lights[:, :3])
        front = cam[:, 2] > 0.1
        cam = cam[front]
        self._draw_lights(canvas, (cam @ self.canvas_K.T)[:, :2] / cam[:, 2:3], np.linalg.norm(cam, axis=1),
                          lights[front, 3])

    def _draw_lights(self, canvas: np.ndarray, uv: np.ndarray, distance: np.ndarray, intensity: np.ndarray) -> None:
        """Draw point lights at canvas positions `uv` with the LEDs' glow: the distractors."""
        h, w = canvas.shape
        peaks = point_source_peak(intensity, distance)
        # Fainter ones are below the noise in every exposure: not worth drawing.
        seen = (uv[:, 0] > -8) & (uv[:, 1] > -8) & (uv[:, 0] < w + 8) & (uv[:, 1] < h + 8) & (peaks > _FAINTEST)
        if seen.any():
            _add_glow(canvas, uv[seen], peaks[seen])

    # --- target ---------------------------------------------------------------------------------------------

    def _draw_target(self, canvas, coverage, target: TargetView, T_camera_body: Transform,
                     T_camera_world: Transform, exposure_s: float) -> list[tuple[np.ndarray, float, float]]:
        h, w = canvas.shape
        pts = T_camera_body.apply(self._part_points)
        if pts[:, 2].min() < _NEAR_M:
            return []
        uv = (pts @ self.canvas_K.T)[:, :2] / pts[:, 2:3]
        distance = float(np.linalg.norm(T_camera_body.translation))
        # Blur: the target's own motion relative to the camera (camera motion blurs the whole frame later).
        v_cam = T_camera_world.apply_vector(target.velocity_world)
        p_cam = T_camera_body.translation
        z = max(p_cam[2], _NEAR_M)
        du = self.canvas_K[0, 0] * (v_cam[0] * z - p_cam[0] * v_cam[2]) / (z * z) * exposure_s
        dv = self.canvas_K[1, 1] * (v_cam[1] * z - p_cam[1] * v_cam[2]) / (z * z) * exposure_s
        defocus = _DEFOCUS_PX_DIOPTRE * abs(1.0 / distance - 1.0) * self.canvas_K[0, 0] / 184.0
        margin = int(np.ceil(np.hypot(du, dv) / 2 + 3 * defocus)) + 2
        x0 = int(np.floor(uv[:, 0].min())) - margin
        y0 = int(np.floor(uv[:, 1].min())) - margin
        x1 = int(np.ceil(uv[:, 0].max())) + margin + 1
        y1 = int(np.ceil(uv[:, 1].max())) + margin + 1
        if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h:
            return []
        pw, ph = x1 - x0, y1 - y0
        ss = int(_clamp(256 // max(pw, ph), 1, 4))
        # Radiance canvases, premultiplied by coverage once downsampled; every part's radiance is above 0, so a
        # part covers wherever its canvas is not 0.
        body_color = np.zeros((ph * ss, pw * ss), np.float32)
        prop_color = np.zeros_like(body_color)
        # Supersampled pixel k has its centre at k; canvas pixel c covers supersampled pixels c*ss .. c*ss+ss-1.
        fixed = np.round(((uv - [x0, y0]) * ss + (ss - 1) / 2) * 16).astype(np.int32)
        # Camera elevation above the drone's rotor plane, as seen from the drone.
        camera_in_body = T_camera_body.inverse().translation
        elevation = float(np.arctan2(camera_in_body[2], np.hypot(camera_in_body[0], camera_in_body[1])))
        shade = 0.65 + 0.35 * _clamp((np.rad2deg(elevation) + 10.0) / 30.0, 0.0, 1.0)
        ambient = self.environment.ambient * shade
        on = np.array(target.leds, dtype=float)
        radiance = self._albedo * (ambient + np.minimum(self._self_light @ on, _SELF_LIGHT_MAX))
        depths = T_camera_body.apply(self._part_centres)[:, 2]
        for index in np.argsort(-depths):
            part = self._parts[index]
            hull = cv2.convexHull(fixed[self._part_slices[index]:self._part_slices[index + 1]])
            value = float(radiance[index])
            if part.kind == "led" and target.leds[part.led]:
                value = ambient
            cv2.fillConvexPoly(prop_color if part.kind == "prop" else body_color, hull, value, cv2.LINE_8, 4)
        body_alpha = cv2.threshold(body_color, 0, 1.0, cv2.THRESH_BINARY)[1]
        prop_cover = cv2.threshold(prop_color, 0, 1.0, cv2.THRESH_BINARY)[1]
        if ss > 1:
            size = (pw, ph)
            body_color = cv2.resize(body_color, size, interpolation=cv2.INTER_AREA)
            body_alpha = cv2.resize(body_alpha, size, interpolation=cv2.INTER_AREA)
            prop_color = cv2.resize(prop_color, size, interpolation=cv2.INTER_AREA)
            prop_cover = cv2.resize(prop_cover, size, interpolation=cv2.INTER_AREA)
        color = body_color
        alpha = body_alpha
        prop_a = prop_cover * _PROP_ALPHA
        prop_c = prop_color * _PROP_ALPHA
        if camera_in_body[2] > cf.PROP_HEIGHT_BODY_M:  # looking down: the spinning props veil the body
            color = prop_c + (1.0 - prop_a) * color
            alpha = prop_a + (1.0 - prop_a) * alpha
        else:
            color = color + (1.0 - alpha) * prop_c
            alpha = alpha + (1.0 - alpha) * prop_a
        if np.hypot(du, dv) > 0.5:
            kernel = _line_kernel(du, dv)
            color = cv2.filter2D(color, -1, kernel, borderType=cv2.BORDER_CONSTANT)
            alpha = cv2.filter2D(alpha, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        if defocus > 0.3:
            color = cv2.GaussianBlur(color, (0, 0), defocus, borderType=cv2.BORDER_CONSTANT)
            alpha = cv2.GaussianBlur(alpha, (0, 0), defocus, borderType=cv2.BORDER_CONSTANT)
        # A lit LED is washed out by what lies behind the drone (a window, a lamp), read before the drone hides it.
        leds = self._visible_leds(target, T_camera_body, camera_in_body, elevation, distance)
        if leds:
            cam = np.array([p for p, _ in leds])
            behind = [_background(canvas, u, v) for u, v in (cam @ self.canvas_K.T)[:, :2] / cam[:, 2:3]]
            leds = [(p, peak, b) for (p, peak), b in zip(leds, behind, strict=True)]
        cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        sub = (slice(cy0 - y0, cy1 - y0), slice(cx0 - x0, cx1 - x0))
        roi = canvas[cy0:cy1, cx0:cx1]
        roi *= 1.0 - alpha[sub]
        roi += color[sub]
        if coverage is not None:
            cov = coverage[cy0:cy1, cx0:cx1]
            cov *= 1.0 - alpha[sub]
            cov += alpha[sub]
        return leds

    def _visible_leds(self, target: TargetView, T_camera_body: Transform, camera_in_body: np.ndarray,
                      elevation: float, distance: float) -> list[tuple[np.ndarray, float]]:
        """Lit LEDs as (camera-frame position, peak radiance), by distance and the angle to their emission axis."""
        toward_camera = camera_in_body[:2] / max(np.linalg.norm(camera_in_body[:2]), 1e-9)
        elevation_deg = np.rad2deg(elevation)
        out = []
        for k, on in enumerate(target.leds):
            if not on:
                continue
            to_camera = camera_in_body - cf.LED_POSITIONS_BODY[k]
            v = led_emission(float(np.arctan2(to_camera[2], np.hypot(to_camera[0], to_camera[1]))))
            if cf.LED_POSITIONS_BODY[k, :2] @ toward_camera < 0:  # far side: partly hidden behind the body
                v *= 0.6 + 0.4 * _clamp(elevation_deg / 25.0, 0.0, 1.0)
            if v > 0:
                peak = point_source_peak(_LED_PEAK_05 * 0.5**2 * cf.LED_EMISSION[k] * v, distance)
                out.append((T_camera_body.apply(cf.LED_POSITIONS_BODY[k]), float(peak)))
        return out

    def _camera_blur_px(
        self, T_camera_world: Transform, motion: CameraMotion, exposure_s: float
    ) -> tuple[float, float]:
        """Image motion at the image centre during the exposure, px (rotation plus translation at 3 m)."""
        omega = T_camera_world.apply_vector(motion.angular_velocity_world)
        velocity = T_camera_world.apply_vector(motion.velocity_world)
        f = self.canvas_K[0, 0]
        # A world point on the optical axis at depth Z moves as dp/dt = -omega x p - v in the camera frame.
        du = -f * (omega[1] + velocity[0] / 3.0) * exposure_s
        dv = f * (omega[0] - velocity[1] / 3.0) * exposure_s
        return float(du), float(dv)
