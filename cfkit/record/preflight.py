"""The recording flight's checks before takeoff: the platform's (`cfkit.flight.preflight`) and the plan's.

`check` confirms a camera frame of the calibration's size, both rigid bodies tracked, both drones on the floor
inside the geofence, unlocked, with enough battery, standing apart, with an approach to the plan's start that
keeps them apart, and sets the exposure where the camera has a parameter for it. Nothing here moves a drone.
"""

from __future__ import annotations

import numpy as np

from cfkit.errors import ConfigError
from cfkit.flight.config import ROLES
from cfkit.flight.control import FlightControl
from cfkit.flight.mission import Preflight
from cfkit.flight.preflight import FlightPorts, check_drones, check_surroundings, environment_of, set_exposure
from cfkit.flight.safety import plan_approach
from cfkit.flight.session import DroneSetpoint
from cfkit.record.config import RecordConfig
from cfkit.record.plan import FlightPlan
from cfkit.record.script import SequenceScript, sequence_script


def start_positions(plan: FlightPlan) -> dict[str, DroneSetpoint]:
    """Where the plan begins, per drone."""
    return {"target": plan.target_setpoint(0.0), "observer": plan.observer_setpoint(0.0)}


def approach_stages(plan: FlightPlan, floor: dict[str, np.ndarray]) -> list[tuple[str, ...]] | None:
    """How to move from above `floor` (vertical takeoff to the start height) to the plan's start, kept apart."""
    starts = start_positions(plan)
    lifted = {role: np.array([floor[role][0], floor[role][1], starts[role].position[2]]) for role in ROLES}
    goals = {role: starts[role].position for role in ROLES}
    return plan_approach(lifted, goals, plan.config.min_separation_m)


def check(ports: FlightPorts, config: RecordConfig, control: FlightControl) -> tuple[Preflight, SequenceScript]:
    """Everything that must hold before takeoff, on open links; returns what held and the sequence's script.

    Raises:
        ConfigError: a check failed (the message says which, and what to do).
        DroneRefused: a drone cannot fly (locked, battery, not on the floor).
        LinkTimeout: the camera or the motion capture sent nothing.
    """
    seen = check_surroundings(ports, config, control)
    limits = seen.limits
    script = sequence_script(config.seed, 0, config.duration_s, limits.geofence_min, limits.geofence_max,
                             seen.calibration, seen.T_body_camera, config.led_mode)
    separation = script.plan.config.min_separation_m
    states = check_drones(ports, seen, config, separation)
    if approach_stages(script.plan, seen.poses) is None:
        raise ConfigError("the drones' moves from takeoff to the plan's start would bring them closer than "
                          f"{separation:g} m; place them elsewhere or choose another --seed")
    exposure = set_exposure(ports.observer, config.exposure)
    preflight = Preflight(seen.calibration, seen.T_body_camera, limits, states, exposure,
                          environment_of(config, ports.mocap))
    return preflight, script
