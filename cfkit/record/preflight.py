"""The recording flight's checks before takeoff: the platform's (`cfkit.flight.preflight`) and the plan's.

`check` confirms a camera frame of the calibration's size, both rigid bodies tracked, both drones on the floor
inside the geofence, unlocked, with enough battery, standing apart, with an approach to the plan's start that
keeps them apart, and sets the exposure where the camera has a parameter for it. Nothing here moves a drone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfkit.errors import ConfigError
from cfkit.flight.config import ROLES
from cfkit.flight.control import FlightControl
from cfkit.flight.preflight import (
    FlightPorts,
    check_camera,
    check_drone,
    first_poses,
    flight_limits,
    load_calibration,
    set_exposure,
)
from cfkit.flight.safety import SafetyLimits, plan_approach
from cfkit.flight.session import DroneSetpoint
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from cfkit.geometry.transforms import Transform
from cfkit.io.ports import DroneState
from cfkit.record.config import RecordConfig
from cfkit.record.plan import FlightPlan
from cfkit.record.script import SequenceScript, sequence_script


@dataclass(frozen=True)
class RecordSetup:
    """What the checks established.

    Attributes:
        calibration: the observer camera's calibration.
        T_body_camera: its extrinsics.
        limits: geofence and safety limits.
        script: the flight plan and LED schedule.
        exposure: the exposure setting's name (or "unknown").
        environment: the room or lab.
        states: role -> state before takeoff.
        floor: role -> position before takeoff (motion capture), m.
    """

    calibration: CameraCalibration
    T_body_camera: Transform
    limits: SafetyLimits
    script: SequenceScript
    exposure: str
    environment: str
    states: dict[str, DroneState]
    floor: dict[str, np.ndarray]


def start_positions(plan: FlightPlan) -> dict[str, DroneSetpoint]:
    """Where the plan begins, per drone."""
    return {"target": plan.target_setpoint(0.0), "observer": plan.observer_setpoint(0.0)}


def approach_stages(plan: FlightPlan, floor: dict[str, np.ndarray]) -> list[tuple[str, ...]] | None:
    """How to move from above `floor` (vertical takeoff to the start height) to the plan's start, kept apart."""
    starts = start_positions(plan)
    lifted = {role: np.array([floor[role][0], floor[role][1], starts[role].position[2]]) for role in ROLES}
    goals = {role: starts[role].position for role in ROLES}
    return plan_approach(lifted, goals, plan.config.min_separation_m)


def check(ports: FlightPorts, config: RecordConfig, control: FlightControl) -> RecordSetup:
    """Everything that must hold before takeoff, on open links.

    Raises:
        ConfigError: a check failed (the message says which, and what to do).
        DroneRefused: a drone cannot fly (locked, battery, not on the floor).
        LinkTimeout: the camera or the motion capture sent nothing.
    """
    calibration = load_calibration(config)
    T_body_camera = camera_extrinsics()
    check_camera(ports.camera, calibration, config)
    poses = first_poses(ports.mocap, config, control)
    limits = flight_limits(config, ports.mocap)
    fence_min, fence_max = limits.geofence_min, limits.geofence_max
    info = getattr(ports.mocap, "info", {}) or {}
    script = sequence_script(config.seed, 0, config.duration_s, fence_min, fence_max, calibration, T_body_camera,
                             config.led_mode)
    states = {role: check_drone(role, ports.link(role), poses[role], limits, config) for role in ROLES}
    floor = {role: poses[role] for role in ROLES}
    separation = script.plan.config.min_separation_m
    apart = float(np.linalg.norm(floor["target"][:2] - floor["observer"][:2]))
    if apart < separation:
        raise ConfigError(f"the drones stand {apart:.2f} m apart; place them at least {separation:g} m apart")
    if approach_stages(script.plan, floor) is None:
        raise ConfigError("the drones' moves from takeoff to the plan's start would bring them closer than "
                          f"{separation:g} m; place them elsewhere or choose another --seed")
    exposure = set_exposure(ports.observer, config.exposure)
    environment = config.environment or str(info.get("environment", ""))
    return RecordSetup(calibration, T_body_camera, limits, script, exposure, environment, states, floor)
