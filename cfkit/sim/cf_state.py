"""Battery and state-estimator models of the simulated Crazyflie.

Neither is a physical model; both reproduce what a client sees over CRTP: `pm.vbat` that sags under load
and drains while flying (a 250 mAh Crazyflie 2.1 battery lasts about 7 minutes in the air), and a state
estimate that is the true pose plus a little noise, with the Kalman filter's position variances jumping
on `kalman.resetEstimation` and converging within about a second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Firmware `pm_stm32f4.c` thresholds, V.
LOW_VOLTAGE_V = 3.2
CRITICAL_VOLTAGE_V = 3.0

PM_STATE_BATTERY = 0
PM_STATE_LOW_POWER = 3


@dataclass
class Battery:
    """A LiPo cell: open-circuit voltage from the state of charge, minus a sag while the motors run.

    Attributes:
        charge: state of charge, 0 (empty) to 1 (full).
        flight_time_s: seconds from full to empty with the motors running.
        idle_time_s: seconds from full to empty on the ground (radio, sensors, AI-deck).
        sag_v: voltage drop under hover load, V.
    """

    charge: float = 0.9
    flight_time_s: float = 420.0
    idle_time_s: float = 9000.0
    sag_v: float = 0.25
    _low_since_s: float | None = field(default=None, init=False, repr=False)

    def step(self, dt: float, motors_on: bool, now_s: float) -> None:
        rate = 1.0 / (self.flight_time_s if motors_on else self.idle_time_s)
        self.charge = max(0.0, self.charge - rate * dt)
        if self.voltage(motors_on) >= LOW_VOLTAGE_V:
            self._low_since_s = None
        elif self._low_since_s is None:
            self._low_since_s = now_s

    def voltage(self, motors_on: bool) -> float:
        """Terminal voltage, V: 4.2 V full, a knee below ~10 % charge, 3.0 V empty."""
        c = self.charge
        open_circuit = 3.0 + 0.9 * c + 0.3 * (1.0 - math.exp(-10.0 * c))
        return open_circuit - (self.sag_v if motors_on else 0.0)

    def level_percent(self) -> int:
        return round(100 * self.charge)

    def pm_state(self, now_s: float) -> int:
        """`pm.state`: low power once the voltage stayed under 3.2 V for 5 s (the firmware's filter)."""
        if self._low_since_s is not None and now_s - self._low_since_s >= 5.0:
            return PM_STATE_LOW_POWER
        return PM_STATE_BATTERY


class Estimator:
    """The onboard state estimate, relative to the true pose.

    The estimate is `true position + offset + noise`. The offset decays to zero (a positioning system is
    always in view) or to what external poses say (`extpos`, weighted by their standard deviation); a reset
    sets it to `kalman.initialX/Y/Z - true` and the variances to their initial values, as the Kalman filter's
    `estimatorKalmanInit` does, after which both converge.

    Args:
        rng: noise source.
        noise_m: standard deviation of the position noise, m.
    """

    INITIAL_VARIANCE = np.array([1.0e4, 1.0e4, 1.0])  # firmware stdDevInitialPosition_xy = 100, _z = 1
    FLOOR_VARIANCE = 2.0e-5
    CONVERGE_S = 0.05
    OFFSET_S = 0.1
    SELF_STD_M = 0.05  # accuracy of the positioning the sim assumes onboard, to weigh external poses against

    def __init__(self, rng: np.random.Generator, noise_m: float = 0.002):
        self._rng = rng
        self.noise_m = noise_m
        self.offset = np.zeros(3)
        self.variance = np.full(3, self.FLOOR_VARIANCE)
        self._target_offset = np.zeros(3)
        self._ext_time_s: float | None = None
        self.noise = np.zeros(3)

    def reset(self, true_position: np.ndarray, initial_position: np.ndarray) -> None:
        self.offset = np.asarray(initial_position, dtype=float) - true_position
        self.variance = self.INITIAL_VARIANCE.copy()

    def external_position(self, measured: np.ndarray, true_position: np.ndarray, std_m: float, now_s: float) -> None:
        """An external position (mocap) arrived: the estimate is pulled toward it."""
        std = max(float(std_m), 1e-6) if math.isfinite(std_m) else self.SELF_STD_M
        weight = self.SELF_STD_M**2 / (self.SELF_STD_M**2 + std**2)
        measured = np.asarray(measured, dtype=float)
        if np.all(np.isfinite(measured)):
            self._target_offset = weight * (measured - true_position)
            self._ext_time_s = now_s

    def step(self, dt: float, now_s: float) -> None:
        if self._ext_time_s is None or now_s - self._ext_time_s > 0.5:
            self._target_offset = np.zeros(3)
        self.offset += (self._target_offset - self.offset) * (1.0 - math.exp(-dt / self.OFFSET_S))
        decay = math.exp(-dt / self.CONVERGE_S)
        self.variance = self.FLOOR_VARIANCE + (self.variance - self.FLOOR_VARIANCE) * decay
        self.noise = self.noise_m * self._rng.standard_normal(3)
