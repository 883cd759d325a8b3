"""Where a tracking flight happens in the room: the observer's plane and start, the target's start and its
trajectory, sized to fit the geofence (see `cfkit.track.trajectories` for the geometry).

The heading is the longer horizontal axis of the geofence (the experiment needs room along the camera axis for
the distance, and across it for the sweeps), pointing from the observer's side of the room to the target's
(judged from where the two stand on the floor). The two start positions are centred in the geofence; the
trajectory's amplitudes shrink, if need be, to keep both drones `margin_m` inside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfkit.errors import ConfigError
from cfkit.track.trajectories import (
    CameraGeometry,
    TrackPlane,
    Trajectory,
    ideal_observer,
    make_trajectory,
    target_start,
)


@dataclass(frozen=True)
class TrackPlan:
    """One tracking experiment, in world coordinates.

    Attributes:
        plane: the observer's plane (its origin is the observer's start).
        camera: the observer camera and the servo's target pixel.
        distance_m: lens-to-target distance along the heading at the start, m.
        target_start: the target's start position (world, m).
        target_yaw_rad: the target's yaw (facing the observer), rad.
        trajectory: the target's offsets on its plane (amplitudes as fitted).
    """

    plane: TrackPlane
    camera: CameraGeometry
    distance_m: float
    target_start: np.ndarray
    target_yaw_rad: float
    trajectory: Trajectory

    def target_position(self, t_s: float) -> np.ndarray:
        """The target's scripted position at time `t_s` of the trajectory (world, m)."""
        dy, dz = self.trajectory.offset(float(np.clip(t_s, 0.0, self.trajectory.duration_s)))
        return self.target_start + dy * self.plane.lateral + np.array([0.0, 0.0, dz])

    def ideal(self, target_world: np.ndarray) -> np.ndarray:
        """The ideal observer position(s) for target position(s) (world, m)."""
        return ideal_observer(target_world, self.plane, self.camera)

    def to_metadata(self) -> dict[str, str]:
        """String values for the recording's `cfkit.track` metadata (enough to recompute the ideal trajectory)."""
        c = self.camera
        return {
            "plane_origin": ",".join(f"{v:.6f}" for v in self.plane.origin),
            "plane_yaw_rad": f"{self.plane.yaw_rad:.6f}",
            "distance_m": f"{self.distance_m:g}",
            "target_start": ",".join(f"{v:.6f}" for v in self.target_start),
            "target_yaw_rad": f"{self.target_yaw_rad:.6f}",
            "trajectory": self.trajectory.name,
            "trajectory_duration_s": f"{self.trajectory.duration_s:g}",
            "amplitude_y_m": f"{self.trajectory.amplitude_y_m:.4f}",
            "amplitude_z_m": f"{self.trajectory.amplitude_z_m:.4f}",
            "target_u_px": f"{c.target_px[0]:g}",
            "target_v_px": f"{c.target_px[1]:g}",
        }


def plan_track(
    geofence_min: tuple[float, float, float],
    geofence_max: tuple[float, float, float],
    floor: dict[str, np.ndarray],
    camera: CameraGeometry,
    trajectory: str,
    duration_s: float,
    distance_m: float = 0.8,
    height_m: float = 1.0,
    amplitude_y_m: float = 0.3,
    amplitude_z_m: float = 0.2,
    period_s: float = 16.0,
    step_s: float = 4.0,
    margin_m: float = 0.3,
) -> TrackPlan:
    """Place the experiment in the room (see the module docstring).

    Args:
        geofence_min: corner of the flight volume (world, m).
        geofence_max: opposite corner.
        floor: role -> where the drone stands before takeoff (world, m).
        camera: the observer camera and the servo's target pixel.
        trajectory: name of the target's trajectory.
        duration_s: its length, s.
        distance_m: lens-to-target distance, m.
        height_m: the observer's height at the start, m (clipped into the geofence).
        amplitude_y_m: requested lateral amplitude, m.
        amplitude_z_m: requested vertical amplitude, m.
        period_s: period of the sweep and the figure eight, s.
        step_s: hold time of each step, s.
        margin_m: both drones stay this far inside the geofence, m.

    Raises:
        ConfigError: the geofence has no room for the distance, or no room to move.
    """
    lo, hi = np.asarray(geofence_min, float), np.asarray(geofence_max, float)
    extent = hi - lo
    centre = (lo + hi) / 2
    axis = 0 if extent[0] >= extent[1] else 1
    direction = float(np.sign(floor["target"][axis] - floor["observer"][axis])) or 1.0
    yaw = (0.0 if axis == 0 else np.pi / 2) + (0.0 if direction > 0 else np.pi)
    lateral_axis = 1 - axis
    if distance_m + 2 * margin_m > extent[axis]:
        raise ConfigError(f"the geofence is {extent[axis]:.2f} m long along the camera axis: no room for a "
                          f"{distance_m:g} m distance and {margin_m:g} m margins (lower --distance)")
    z = float(np.clip(height_m, lo[2] + margin_m, hi[2] - margin_m)) if extent[2] > 2 * margin_m else float(centre[2])
    # A first plane at the centre gives the target's offset from the observer; then centre the pair.
    heading = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    probe = TrackPlane(np.array([centre[0], centre[1], z]), yaw)
    start = target_start(probe, camera, distance_m)
    along = float((start - probe.origin) @ heading)
    origin = probe.origin - heading * along / 2
    plane = TrackPlane(origin, yaw)
    start = target_start(plane, camera, distance_m)
    room_y = extent[lateral_axis] / 2 - margin_m
    low_z, high_z = lo[2] + margin_m, hi[2] - margin_m
    room_z = min(min(z, start[2]) - low_z, high_z - max(z, start[2]))
    if room_y <= 0 or room_z < 0:
        raise ConfigError(f"the geofence leaves no room to move with {margin_m:g} m margins")
    fitted = make_trajectory(trajectory, duration_s, min(amplitude_y_m, room_y), min(amplitude_z_m, room_z),
                             period_s, step_s)
    return TrackPlan(plane, camera, float(distance_m), start, float(np.arctan2(-heading[1], -heading[0])), fitted)
