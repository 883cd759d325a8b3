"""The script of one sequence: flight plan and LED schedule, derived from a seed the same way everywhere.

`cfkit sim generate` (virtual time) and `cfkit record` (real drones, or the simulator in real time) both call
`sequence_script`, so a seed and a sequence index give the same flight and the same LED switches in both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfkit.flight.led_schedule import LedSchedule, make_schedule
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.record.plan import FlightPlan, PlanConfig


@dataclass(frozen=True)
class SequenceScript:
    """What both drones and the LEDs do during the scripted part of a sequence (time 0 = its start).

    Attributes:
        plan: both drones' trajectories.
        schedule: the target's LED switches.
        world_seed: a seed for whatever else the sequence needs (the simulated world's wobble and noise).
    """

    plan: FlightPlan
    schedule: LedSchedule
    world_seed: int


def sequence_seeds(seed: int, index: int) -> tuple[np.random.SeedSequence, ...]:
    """The three independent seeds of sequence `index` of a run seeded `seed`: world, plan, LED schedule."""
    return tuple(np.random.SeedSequence([int(seed), int(index)]).spawn(3))


def sequence_script(
    seed: int,
    index: int,
    duration_s: float,
    geofence_min: tuple[float, float, float],
    geofence_max: tuple[float, float, float],
    calibration: CameraCalibration,
    T_body_camera: Transform,
    led_mode: str,
    led_interval_s: tuple[float, float] = (1.0, 4.0),
    distance_range_m: tuple[float, float] = (0.2, 2.0),
) -> SequenceScript:
    """Plan the flight and the LED schedule of one sequence.

    Args:
        seed: the run's seed.
        index: the sequence's index within the run (0 for a single `cfkit record`).
        duration_s: length of the scripted part, s.
        geofence_min: corner of the flight volume (world, m).
        geofence_max: opposite corner.
        calibration: the observer camera (the target's waypoints are chosen in its image).
        T_body_camera: the observer camera's extrinsics.
        led_mode: LED schedule mode (`cfkit.flight.led_schedule.LED_MODES`).
        led_interval_s: range of the random intervals between LED switches, s.
        distance_range_m: camera-to-target distances the plan covers, m.

    Raises:
        ConfigError: a geofence too small to fly in, an unknown LED mode.
    """
    world, plan_seed, led_seed = sequence_seeds(seed, index)
    config = PlanConfig(duration_s=duration_s, geofence_min=tuple(float(v) for v in geofence_min),
                        geofence_max=tuple(float(v) for v in geofence_max),
                        distance_range_m=tuple(float(v) for v in distance_range_m))
    plan = FlightPlan(config, calibration, T_body_camera, np.random.default_rng(plan_seed))
    schedule = make_schedule(led_mode, duration_s, np.random.default_rng(led_seed), tuple(led_interval_s))
    return SequenceScript(plan, schedule, int(world.generate_state(1)[0]))
