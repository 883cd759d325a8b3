"""Setpoint priority, the setpoint watchdog and the controller's target of the simulated Crazyflie (`commander.c`).

`Setpoints` owns the latest streamed setpoint (from the commander ports or an onboard app), whether streams
hold the priority over the high-level planner, when a setpoint last arrived, and the watchdog that levels the
drone out after 0.5 s without one and stops its motors after 2 s. It hands every setpoint, streamed or planned,
to the dynamics in estimate coordinates (`track`), which is what the `ctrltarget` logs show.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cfkit.angles import wrap_angle
from cfkit.sim.cf_motors import HOVER_THRUST
from cfkit.sim.cf_supervisor import SupervisorState
from cfkit.sim.dynamics import GRAVITY_M_S2

if TYPE_CHECKING:
    from cfkit.sim.crazyflie import SimCrazyflie

logger = logging.getLogger(__name__)

WDT_LEVEL_OUT_S = 0.5  # COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_SHUTDOWN_S = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN


@dataclass
class Stream:
    """The latest streamed (port 3 / 7, or onboard app) setpoint."""

    kind: str  # "stop", "position", "velocity", "hover", "attitude"
    position: np.ndarray  # target position (hover: integrated), m
    velocity: np.ndarray  # m/s, world
    yaw: float  # rad (integrated for rate modes)
    yaw_rate: float = 0.0  # rad/s


class Setpoints:
    """The commander of one simulated Crazyflie (see the module docstring).

    `boot()` sets the power-on state; the firmware calls it at every (re)boot.

    Args:
        firmware: the firmware it commands.
    """

    def __init__(self, firmware: SimCrazyflie):
        self.fw = firmware

    def boot(self) -> None:
        """Power-on: no stream, the controller holding the estimated position."""
        fw = self.fw
        self.stream: Stream | None = None
        self.priority = False  # streams outrank the high-level planner
        self.last_setpoint_s = fw.world.time_s
        self.levelled = False  # the watchdog levelled the drone out
        self.target = (fw.estimated_position(), fw.dynamics.state.yaw)  # the controller's, in estimate coordinates

    # ------------------------------------------------------------------ streams

    def stop(self) -> None:
        """A stop setpoint: motors off."""
        self.set(Stream("stop", self.fw.estimated_position(), np.zeros(3), self.fw.dynamics.state.yaw))

    def set(self, stream: Stream) -> None:
        """A streamed setpoint arrived: it takes the priority and runs at once (a non-finite one is dropped)."""
        if not all(math.isfinite(x) for x in (*stream.position, *stream.velocity, stream.yaw, stream.yaw_rate)):
            self.fw.malformed += 1
            return
        self.stream = stream
        self.priority = True
        self.last_setpoint_s = self.fw.world.time_s
        # A streamed setpoint outranks the high-level commander, which forgets its plan (`commander.c`) but not
        # that it is flying: after notify-setpoint-stop, go_to and land start from where the drone is.
        self.fw.planner.segment = None
        self._unlevel()
        if stream.kind == "stop":
            self.fw.motors.cut()
        else:
            self.fw.motors.start()
        self.apply(0.0)

    def rate(self, kind: str, velocity: np.ndarray, rate_deg_s: float, height: float | None = None) -> None:
        """Velocity-like setpoints: the target position and yaw are integrated every cycle."""
        prev = self.stream
        if prev is not None and prev.kind in ("velocity", "hover", "attitude") and not self.levelled:
            position, yaw = prev.position.copy(), prev.yaw
        else:
            position, yaw = self.fw.estimated_position(), self.fw.dynamics.state.yaw
        if height is not None:
            position[2] = height
        self.set(Stream(kind, position, velocity, yaw, math.radians(rate_deg_s)))

    def attitude(
        self, roll_deg: float, pitch_deg: float, rate_deg_s: float, thrust: float | None,
        height: float | None = None, vz: float | None = None,
    ) -> None:
        """Roll/pitch/thrust setpoints, approximated as velocity commands (there is no attitude model).

        Thrust under 1000 stops the motors: that is what cflib's `close_link` sends. Tilt maps to a horizontal
        velocity of `g tan(angle) * 0.5 s`, thrust to a climb rate of +-1 m/s around hover thrust.
        """
        if thrust is not None and thrust < 1000:
            self.stop()
            return
        yaw = self.fw.dynamics.state.yaw
        # Firmware (legacy) axes: positive pitch is nose up, so forward flight is negative pitch.
        ax = -GRAVITY_M_S2 * math.tan(math.radians(max(-30.0, min(30.0, pitch_deg))))
        ay = -GRAVITY_M_S2 * math.tan(math.radians(max(-30.0, min(30.0, roll_deg))))
        c, s = math.cos(yaw), math.sin(yaw)
        v = 0.5 * np.array([c * ax - s * ay, s * ax + c * ay, 0.0])
        if vz is not None:
            v[2] = vz
        elif thrust is not None and height is None:
            v[2] = max(-1.0, min(1.0, (thrust - HOVER_THRUST) / 10000.0))
        self.rate("hover" if height is not None else "attitude", v, rate_deg_s, height=height)

    def app(self, kind: str, position: Sequence[float], velocity: Sequence[float], yaw: float) -> None:
        """An onboard app's setpoint (see `SimCrazyflie.app_setpoint`)."""
        p, v = np.array(position, dtype=float), np.array(velocity, dtype=float)
        if kind == "velocity":
            self.set(Stream("velocity", self.fw.estimated_position(), v, float(yaw)))
        elif kind == "position":
            self.set(Stream("position", p, np.zeros(3), float(yaw)))
        elif kind == "descend":
            # The position integrates the vertical speed every cycle, as a hover setpoint's height does.
            prev = self.stream
            if prev is not None and prev.kind == "hover" and not self.levelled:
                p[2] = prev.position[2]
            self.set(Stream("hover", p, np.array([0.0, 0.0, v[2]]), float(yaw)))
        elif kind == "stop":
            self.stop()
        else:
            raise ValueError(f"unknown app setpoint kind {kind!r}")

    def relax_priority(self) -> None:
        """Streams give the priority back: the high-level commander may take over."""
        self.priority = False

    # ------------------------------------------------------------------ the planner's side

    def planned(self) -> None:
        """The planner took over with a new segment: the stream is dropped and a levelled drone flies again."""
        self.last_setpoint_s = self.fw.world.time_s
        self.stream = None
        self._unlevel()

    def pulled(self) -> None:
        """The stabilizer pulled a setpoint from the planner this cycle."""
        self.last_setpoint_s = self.fw.world.time_s

    def _unlevel(self) -> None:
        if self.levelled:
            self.levelled = False
            if self.fw.supervisor.state == SupervisorState.WARNING_LEVEL_OUT:
                self.fw.supervisor.set_state(SupervisorState.FLYING)

    # ------------------------------------------------------------------ every cycle

    def expire_priority(self, now_s: float) -> None:
        """A stale stream gives the priority back, as the firmware's commander did up to 2023.02, so the
        high-level commander can take over (e.g. after cflib's close_link sent its zero setpoint)."""
        if self.priority and now_s - self.last_setpoint_s > WDT_LEVEL_OUT_S:
            self.priority = False

    def follow(self, dt: float) -> None:
        """Integrate and apply the stream by `dt`, unless the watchdog levelled the drone out."""
        if not self.levelled:
            self.apply(dt)

    def apply(self, dt: float) -> None:
        """The stream, integrated by `dt`, to the dynamics."""
        st = self.stream
        if st is None or st.kind == "stop" or not self.fw.motors.on:
            return
        st.yaw = wrap_angle(st.yaw + st.yaw_rate * dt)
        if st.kind == "velocity":
            self.fw.dynamics.set_velocity_setpoint(st.velocity, yaw=st.yaw)
            st.position = self.fw.estimated_position()
            self.target = (st.position.copy(), st.yaw)
            return
        if st.kind in ("hover", "attitude"):
            st.position = st.position + st.velocity * dt
            st.position[2] = max(0.0, st.position[2])
        self.track(st.position, st.yaw, st.velocity)

    def track(self, position: np.ndarray, yaw: float, velocity: np.ndarray) -> None:
        """Hand a setpoint in estimate coordinates to the dynamics (the controller acts on the estimate)."""
        self.target = (np.asarray(position, dtype=float).copy(), float(yaw))
        target = self.target[0] - self.fw.estimator.offset
        target[2] = max(0.0, target[2])
        self.fw.dynamics.set_position_setpoint(target, yaw=yaw, velocity=velocity)

    def watchdog(self, now_s: float) -> None:
        """No setpoint for 0.5 s: level out (hold the height, stop moving); for 2 s: motors off."""
        fw = self.fw
        if not fw.motors.on or fw.planner.segment is not None:
            return
        age = now_s - self.last_setpoint_s
        if age > WDT_SHUTDOWN_S:
            logger.info("%s: setpoint watchdog: no setpoint for %.1f s, motors off", fw.role, age)
            fw.supervisor.emergency_stop("setpoint watchdog")
        elif age > WDT_LEVEL_OUT_S and not self.levelled:
            self.levelled = True
            hold = fw.estimated_position()
            if self.stream is not None and self.stream.kind in ("position", "hover"):
                hold[2] = self.stream.position[2]
            self.track(hold, fw.dynamics.state.yaw, np.zeros(3))
            if fw.supervisor.state == SupervisorState.FLYING:
                fw.supervisor.set_state(SupervisorState.WARNING_LEVEL_OUT)
