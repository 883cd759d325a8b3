"""The stock firmware's log variables and parameters in the simulated Crazyflie, and what writing them does.

`log_vars` and `param_vars` declare the TOC entries stock cflib and `cfkit record` use (state estimate,
stabilizer, Kalman variances, accelerometer, gyro, controller target, external pose, power management,
supervisor; LEDs, estimator and controller choice, Kalman reset, group mask, timeouts, firmware revision),
each reading the firmware's current state. The simulated observer also has `camera.exposure`. Onboard apps add
their own entries (`FirmwareApp`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from cfkit.exposure import EXPOSURES
from cfkit.sim.cf_supervisor import BIT_CAN_FLY, BIT_FLYING
from cfkit.sim.cf_toc import LogVar, ParamVar
from cfkit.sim.crtp import (
    LOG_FLOAT,
    LOG_INT8,
    LOG_UINT8,
    LOG_UINT16,
    PARAM_FLOAT,
    PARAM_UINT8,
    PARAM_UINT16,
    PARAM_UINT32,
)

if TYPE_CHECKING:
    from cfkit.sim.crazyflie import SimCrazyflie

EXPOSURE_PARAM = "camera.exposure"  # simulated observer only: index into cfkit.exposure.EXPOSURES


def log_vars(fw: SimCrazyflie) -> list[LogVar]:
    """The firmware's own log variables (read under the firmware's lock)."""

    def v(group: str, name: str, type_code: int, read: Callable[[], float]) -> LogVar:
        return LogVar(group, name, type_code, read)

    def est(key: str) -> float:
        return float(fw.logged[key])

    def ext(i: int) -> float:
        return float(fw.localization.position[i])

    def ext_q(i: int) -> float:
        return float(fw.localization.quaternion[i])

    def vbat() -> float:
        return fw.battery.voltage(fw.motors.on)

    f = LOG_FLOAT
    return [
        v("stateEstimate", "x", f, lambda: est("x")),
        v("stateEstimate", "y", f, lambda: est("y")),
        v("stateEstimate", "z", f, lambda: est("z")),
        v("stateEstimate", "vx", f, lambda: est("vx")),
        v("stateEstimate", "vy", f, lambda: est("vy")),
        v("stateEstimate", "vz", f, lambda: est("vz")),
        v("stateEstimate", "roll", f, lambda: est("roll")),
        v("stateEstimate", "pitch", f, lambda: est("pitch")),
        v("stateEstimate", "yaw", f, lambda: est("yaw")),
        v("stateEstimate", "qx", f, lambda: est("qx")),
        v("stateEstimate", "qy", f, lambda: est("qy")),
        v("stateEstimate", "qz", f, lambda: est("qz")),
        v("stateEstimate", "qw", f, lambda: est("qw")),
        v("stabilizer", "roll", f, lambda: est("roll")),
        v("stabilizer", "pitch", f, lambda: est("pitch")),
        v("stabilizer", "yaw", f, lambda: est("yaw")),
        v("stabilizer", "thrust", f, lambda: est("thrust")),
        v("kalman", "stateX", f, lambda: est("x")),
        v("kalman", "stateY", f, lambda: est("y")),
        v("kalman", "stateZ", f, lambda: est("z")),
        v("kalman", "varPX", f, lambda: float(fw.estimator.variance[0])),
        v("kalman", "varPY", f, lambda: float(fw.estimator.variance[1])),
        v("kalman", "varPZ", f, lambda: float(fw.estimator.variance[2])),
        v("acc", "x", f, lambda: est("accx")),
        v("acc", "y", f, lambda: est("accy")),
        v("acc", "z", f, lambda: est("accz")),
        v("gyro", "x", f, lambda: 0.0),
        v("gyro", "y", f, lambda: 0.0),
        v("gyro", "z", f, lambda: math.degrees(fw.dynamics.state.yaw_rate)),
        v("ctrltarget", "x", f, lambda: est("tx")),
        v("ctrltarget", "y", f, lambda: est("ty")),
        v("ctrltarget", "z", f, lambda: est("tz")),
        v("ctrltarget", "yaw", f, lambda: est("tyaw")),
        v("locSrv", "x", f, lambda: ext(0)),
        v("locSrv", "y", f, lambda: ext(1)),
        v("locSrv", "z", f, lambda: ext(2)),
        v("locSrv", "qx", f, lambda: ext_q(0)),
        v("locSrv", "qy", f, lambda: ext_q(1)),
        v("locSrv", "qz", f, lambda: ext_q(2)),
        v("locSrv", "qw", f, lambda: ext_q(3)),
        v("pm", "vbat", f, vbat),
        v("pm", "vbatMV", LOG_UINT16, lambda: round(1000 * vbat())),
        v("pm", "state", LOG_INT8, lambda: fw.battery.pm_state(fw.world.time_s)),
        v("pm", "batteryLevel", LOG_UINT8, lambda: fw.battery.level_percent()),
        v("supervisor", "info", LOG_UINT16, lambda: fw.supervisor_info),
        v("sys", "canfly", LOG_UINT8, lambda: bool(fw.supervisor_info & (1 << BIT_CAN_FLY))),
        v("sys", "isFlying", LOG_UINT8, lambda: bool(fw.supervisor_info & (1 << BIT_FLYING))),
        v("sys", "isTumbled", LOG_UINT8, lambda: 0),
    ]


def param_vars(fw: SimCrazyflie) -> list[ParamVar]:
    """The firmware's own parameters, with their side effects on `fw`."""
    u8, u16, u32, fl = PARAM_UINT8, PARAM_UINT16, PARAM_UINT32, PARAM_FLOAT

    def on_led(value: float) -> None:
        if fw.role == "target":
            fw.world.led_bitmask = int(value) & 0xFF

    def on_exposure(value: float) -> None:
        fw.world.exposure = min(int(value), len(EXPOSURES) - 1)  # larger values: the brightest setting

    def on_stop(value: float) -> None:
        if value:
            fw.supervisor.emergency_stop("param stabilizer.stop")

    def on_reset_estimation(value: float) -> None:
        if value:
            initial = np.array([fw.params[f"kalman.initial{axis}"] for axis in "XYZ"])
            fw.estimator.reset(fw.dynamics.position, initial)
            # The Kalman task clears the flag itself (without telling the client), as `estimator_kalman.c` does.
            fw.params.set_quietly("kalman.resetEstimation", 0)
            fw.refresh_estimate()

    # The stock AI-deck has no exposure parameter; the simulated observer's camera has one (an index into
    # `EXPOSURES`), so that `cfkit record --exposure` can set it over CRTP like any other parameter.
    camera = [ParamVar("camera", "exposure", u8, 1, on_write=on_exposure)] if fw.role == "observer" else []
    return [
        *camera,
        ParamVar("led", "bitmask", u8, 0, on_write=on_led),
        ParamVar("stabilizer", "estimator", u8, 2, core=True),
        ParamVar("stabilizer", "controller", u8, 1, core=True),
        ParamVar("stabilizer", "stop", u8, 0, core=True, on_write=on_stop),
        ParamVar("kalman", "resetEstimation", u8, 0, core=True, on_write=on_reset_estimation),
        ParamVar("kalman", "initialX", fl, 0.0),
        ParamVar("kalman", "initialY", fl, 0.0),
        ParamVar("kalman", "initialZ", fl, 0.0),
        ParamVar("commander", "enHighLevel", u8, 0, core=True),  # deprecated no-op, as in the firmware
        ParamVar("hlCommander", "groupmask", u8, 0, core=True),
        ParamVar("locSrv", "extPosStdDev", fl, 0.01),
        ParamVar("locSrv", "extQuatStdDev", fl, 4.5e-3),
        ParamVar("supervisor", "prefltTimeout", u16, 30000, persistent=True),
        ParamVar("supervisor", "landedTimeout", u16, 3000, persistent=True),
        ParamVar("firmware", "revision0", u32, 0x5EED0C5F, readonly=True, core=True),
        ParamVar("firmware", "revision1", u16, 0, readonly=True, core=True),
        ParamVar("firmware", "modified", u8, 0, readonly=True, core=True),
        ParamVar("cpu", "flash", u16, 1024, readonly=True, core=True),
    ]
