"""Scripted flights for data collection: where both drones go, planned ahead from a seed.

The observer drifts slowly (position and yaw) through the flight volume so backgrounds vary. The target
hops between waypoints chosen *in the observer's image*: each waypoint is the candidate pixel and distance
that best fills the image-plane occupancy grid and the distance histogram so far, placed in the world
through the observer's planned camera pose at the time the target gets there, and kept only if it lies
inside the geofence and never comes closer to the observer than the minimum separation. Segments are
minimum-jerk, with durations that respect the speed and acceleration limits, so setpoints are smooth.

The same plan drives `cfkit sim generate` (in virtual time) and `cfkit record` (streamed to real drones).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfkit.errors import ConfigError
from cfkit.flight.safety import MIN_SEPARATION_M
from cfkit.flight.session import DroneSetpoint
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform, quat_from_euler, quat_to_matrix

# Minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 peaks at 1.875 d/T in speed, 5.774 d/T^2 in acceleration.
_MJ_PEAK_SPEED = 1.875
_MJ_PEAK_ACCEL = 5.7735


@dataclass(frozen=True)
class PlanConfig:
    """Limits and shape of a scripted flight.

    Attributes:
        duration_s: length of the sequence, s.
        geofence_min: corner of the box both drones must stay in (world, m).
        geofence_max: opposite corner.
        distance_range_m: camera-to-target distances to cover, m.
        min_separation_m: closest the two drones' centres may come, m.
        target_max_speed_m_s: target speed limit, m/s.
        target_max_accel_m_s2: target acceleration limit, m/s^2.
        observer_max_speed_m_s: observer speed limit, m/s (slow, so the target stays in view).
        observer_max_yaw_rate_rad_s: observer yaw-rate limit, rad/s.
        dwell_s: range of pauses at target waypoints, s.
        image_margin_px: waypoints keep this far inside the image.
        grid: image-plane occupancy grid (columns, rows) the waypoints try to fill evenly.
    """

    duration_s: float
    geofence_min: tuple[float, float, float]
    geofence_max: tuple[float, float, float]
    distance_range_m: tuple[float, float] = (0.2, 2.0)
    min_separation_m: float = MIN_SEPARATION_M
    target_max_speed_m_s: float = 0.6
    target_max_accel_m_s2: float = 1.0
    observer_max_speed_m_s: float = 0.15
    observer_max_yaw_rate_rad_s: float = np.deg2rad(8.0)
    dwell_s: tuple[float, float] = (0.0, 0.6)
    image_margin_px: float = 12.0
    grid: tuple[int, int] = (8, 8)

    def __post_init__(self) -> None:
        lo, hi = np.array(self.geofence_min), np.array(self.geofence_max)
        if self.duration_s <= 0:
            raise ConfigError(f"duration must be positive, got {self.duration_s} s")
        if np.any(hi - lo < [1.0, 1.0, 0.5]):
            raise ConfigError(f"geofence {tuple(lo)} .. {tuple(hi)} is too small to fly two drones in (need at "
                              "least 1 x 1 x 0.5 m)")
        if not 0 < self.distance_range_m[0] < self.distance_range_m[1]:
            raise ConfigError(f"bad distance range {self.distance_range_m}")


@dataclass(frozen=True)
class Segment:
    """A minimum-jerk move from `start` to `end` over `[t0, t1]` (any dimension: position, or yaw)."""

    t0: float
    t1: float
    start: np.ndarray
    end: np.ndarray

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Value and rate at time `t` (clamped to the segment)."""
        duration = self.t1 - self.t0
        tau = float(np.clip((t - self.t0) / duration, 0.0, 1.0)) if duration > 0 else 1.0
        s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
        ds = 30 * tau * tau * (1 - tau) ** 2 / duration if duration > 0 else 0.0
        delta = self.end - self.start
        return self.start + s * delta, ds * delta


def min_jerk_duration(distance: float, max_speed: float, max_accel: float, minimum_s: float = 0.5) -> float:
    """Shortest minimum-jerk duration covering `distance` within the speed and acceleration limits."""
    return max(minimum_s, _MJ_PEAK_SPEED * distance / max_speed, np.sqrt(_MJ_PEAK_ACCEL * distance / max_accel))


class _Track:
    """Piecewise minimum-jerk trajectory."""

    def __init__(self, start: np.ndarray):
        self.segments: list[Segment] = []
        self.start = np.asarray(start, dtype=float)

    @property
    def end_time(self) -> float:
        return self.segments[-1].t1 if self.segments else 0.0

    @property
    def end_value(self) -> np.ndarray:
        return self.segments[-1].end if self.segments else self.start

    def add(self, t1: float, end: np.ndarray, t0: float | None = None) -> None:
        t0 = self.end_time if t0 is None else t0
        if t0 > self.end_time:  # hold still until t0
            self.segments.append(Segment(self.end_time, t0, self.end_value, self.end_value))
        self.segments.append(Segment(t0, t1, self.end_value, np.asarray(end, dtype=float)))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.segments or t <= self.segments[0].t0:
            return self.start.copy(), np.zeros_like(self.start)
        for segment in self.segments:
            if t <= segment.t1:
                return segment.sample(t)
        return self.end_value.copy(), np.zeros_like(self.start)


class FlightPlan:
    """Both drones' trajectories for one sequence.

    Args:
        config: limits and shape.
        calibration: the observer camera (waypoints are chosen in its image).
        T_body_camera: its extrinsics.
        rng: the plan's random source (seeded: same seed, same flight).
    """

    def __init__(self, config: PlanConfig, calibration: CameraCalibration, T_body_camera: Transform,
                 rng: np.random.Generator):
        self.config = config
        self.calibration = calibration
        self.T_body_camera = T_body_camera
        self._rng = rng
        self._lo = np.array(config.geofence_min, dtype=float)
        self._hi = np.array(config.geofence_max, dtype=float)
        self._plan_observer()
        self._plan_target()

    # --- observer ---------------------------------------------------------------------------------------------

    def _observer_area(self) -> tuple[np.ndarray, np.ndarray]:
        # Keep the observer away from the fence so there is room for the target in front of it.
        margin = np.array([0.6, 0.6, 0.0])
        lo, hi = self._lo + margin, self._hi - margin
        lo[2] = max(self._lo[2], 0.4)
        hi[2] = max(lo[2] + 0.1, min(self._hi[2], 1.6))
        return lo, hi

    def _view_room(self, position: np.ndarray, yaw: float) -> float:
        """How far the geofence extends ahead of a camera at `position` looking along `yaw` (m, up to 2.5)."""
        direction = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        for reach in np.arange(0.2, 2.51, 0.1):
            if not self.inside(position + direction * reach, margin=0.2):
                return float(reach - 0.1)
        return 2.5

    def _plan_observer(self) -> None:
        cfg = self.config
        lo, hi = self._observer_area()
        rng = self._rng
        best = None
        for _ in range(200):  # a start that looks into the room
            position, yaw = rng.uniform(lo, hi), rng.uniform(-np.pi, np.pi)
            room = self._view_room(position, yaw)
            if best is None or room > best[2]:
                best = (position, yaw, room)
            if room >= 2.0:
                break
        position, yaw = best[0], best[1]
        self._observer_position = _Track(position)
        self._observer_yaw = _Track(np.array([yaw]))
        t = 0.0
        while t < cfg.duration_s + 1.0:
            candidates = []
            for _ in range(30):
                step = rng.normal(0.0, 0.6, 3) * [1.0, 1.0, 0.4]
                new_position = np.clip(position + step, lo, hi)
                new_yaw = yaw + rng.uniform(-np.deg2rad(50), np.deg2rad(50))
                candidates.append((self._view_room(new_position, new_yaw), new_position, new_yaw))
            room, new_position, new_yaw = max(candidates, key=lambda c: c[0] + 0.1 * rng.random())
            duration = max(
                min_jerk_duration(np.linalg.norm(new_position - position), cfg.observer_max_speed_m_s, 0.3),
                _MJ_PEAK_SPEED * abs(new_yaw - yaw) / cfg.observer_max_yaw_rate_rad_s,
            )
            self._observer_position.add(t + duration, new_position, t)
            self._observer_yaw.add(t + duration, np.array([new_yaw]), t)
            position, yaw = new_position, new_yaw
            t += duration + rng.uniform(0.0, 2.0)

    def observer_setpoint(self, t: float) -> DroneSetpoint:
        """The observer's setpoint at time `t` (s from the start)."""
        position, velocity = self._observer_position.sample(t)
        yaw, _ = self._observer_yaw.sample(t)
        return DroneSetpoint(position, velocity, float(yaw[0]))

    def camera_pose(self, t: float) -> Transform:
        """`T_world_camera` of the observer as planned (level, at its setpoint) at time `t`."""
        setpoint = self.observer_setpoint(t)
        body = Transform(quat_to_matrix(quat_from_euler(0.0, 0.0, setpoint.yaw)), setpoint.position)
        return body @ self.T_body_camera

    # --- target -----------------------------------------------------------------------------------------------

    def inside(self, point: np.ndarray, margin: float = 0.0) -> bool:
        """Whether a point lies inside the geofence, at least `margin` metres from its walls."""
        return bool(np.all(point >= self._lo + margin) and np.all(point <= self._hi - margin))

    def _world_point(self, T_world_camera: Transform, u: float, v: float, distance: float) -> np.ndarray:
        ray = self.calibration.unproject(np.array([[u, v]]))[0]
        return T_world_camera.apply(ray / np.linalg.norm(ray) * distance)

    def _plan_target(self) -> None:
        cfg = self.config
        rng = self._rng
        cols, rows = cfg.grid
        self._coverage = np.zeros((rows, cols))
        self._distance_bins = np.linspace(*cfg.distance_range_m, 7)
        self._distance_counts = np.zeros(len(self._distance_bins) - 1)
        start = self._choose_waypoint(0.0, None)
        if start is None:
            raise ConfigError("cannot place the target in front of the observer inside the geofence")
        self._target_position = _Track(start[0])
        self._target_yaw = _Track(np.array([rng.uniform(-np.pi, np.pi)]))
        position, t = start[0], 0.0
        while t < cfg.duration_s:
            choice = self._choose_waypoint(t, position)
            if choice is None:  # nothing reachable from here: wait a moment for the observer to move on
                self._count_frames(t, t + 0.5)
                t += 0.5
                continue
            end, duration = choice
            self._target_position.add(t + duration, end, t)
            yaw = self._target_yaw.end_value + rng.uniform(-1.2, 1.2)
            self._target_yaw.add(t + duration, yaw, t)
            position = end
            t_next = t + duration + rng.uniform(*cfg.dwell_s)
            self._count_frames(t, t_next)
            t = t_next

    def _count_frames(self, t0: float, t1: float, rate_hz: float = 10.0) -> None:
        """Add where the planned target appears in the planned image over `[t0, t1)` to the coverage counts,
        so the next waypoint goes where frames are still missing (not merely where no waypoint was)."""
        cols, rows = self.config.grid
        cal = self.calibration
        for t in np.arange(t0, t1, 1.0 / rate_hz):
            T_camera_world = self.camera_pose(t).inverse()
            p_cam = T_camera_world.apply(self._target_position.sample(t)[0])
            uv = cal.project(p_cam[None])[0]
            if not np.isfinite(uv).all() or not cal.contains(uv[None])[0]:
                continue
            row, col = min(rows - 1, int(uv[1] / cal.height * rows)), min(cols - 1, int(uv[0] / cal.width * cols))
            self._coverage[row, col] += 1
            d_bin = int(np.searchsorted(self._distance_bins, np.linalg.norm(p_cam))) - 1
            self._distance_counts[int(np.clip(d_bin, 0, len(self._distance_counts) - 1))] += 1

    def _choose_waypoint(self, t: float, position: np.ndarray | None) -> tuple[np.ndarray, float] | None:
        cfg = self.config
        rng = self._rng
        cal = self.calibration
        m = cfg.image_margin_px
        cols, rows = cfg.grid
        best, best_score = None, np.inf
        for _ in range(40):
            u = rng.uniform(m, cal.width - 1 - m)
            v = rng.uniform(m, cal.height - 1 - m)
            distance = rng.uniform(*cfg.distance_range_m)
            duration = 2.0
            for _ in range(2):  # where the camera will be when the target arrives
                point = self._world_point(self.camera_pose(t + duration), u, v, distance)
                if position is None:
                    duration = 0.0
                    break
                duration = min_jerk_duration(np.linalg.norm(point - position), cfg.target_max_speed_m_s,
                                             cfg.target_max_accel_m_s2)
            if not self.inside(point, margin=0.1) or not self._separated(t, duration, position, point):
                continue
            cell = (min(rows - 1, int(v / cal.height * rows)), min(cols - 1, int(u / cal.width * cols)))
            d_bin = min(len(self._distance_counts) - 1, int(np.searchsorted(self._distance_bins, distance) - 1))
            # Fewest frames so far in this cell and at this distance (distance bins are 8x larger than cells).
            score = self._coverage[cell] + self._distance_counts[max(0, d_bin)] / 8 + rng.random()
            if score < best_score:
                best, best_score = (point, duration, cell, d_bin), score
        if best is None:
            return None
        point, duration, _, _ = best
        return point, duration

    def _separated(self, t: float, duration: float, start: np.ndarray | None, end: np.ndarray) -> bool:
        """The straight move stays at least the minimum separation from the observer's planned path."""
        if start is None:
            return np.linalg.norm(end - self.observer_setpoint(t).position) >= self.config.min_separation_m
        for s in np.linspace(0.0, 1.0, 9):
            point = start + s * (end - start)
            if np.linalg.norm(point - self.observer_setpoint(t + s * duration).position) < self.config.min_separation_m:
                return False
        return True

    def target_setpoint(self, t: float) -> DroneSetpoint:
        """The target's setpoint at time `t` (s from the start)."""
        position, velocity = self._target_position.sample(t)
        yaw, _ = self._target_yaw.sample(t)
        return DroneSetpoint(position, velocity, float(yaw[0]))
