"""The high-level commander of the simulated Crazyflie and its CRTP port (8), as `crtp_commander_high_level.c`.

`HighLevelCommander` owns the planner's state (idle, flying, landing) and its current `Segment`, decodes the
takeoff, land, go_to, stop and group-mask commands of 8:0 and answers each with `[cmd][group][id][error]`, and
every cycle hands the segment's setpoint to the controller. Streamed setpoints outrank it (EBUSY until
notify-setpoint-stop); spirals and uploaded trajectories are not simulated (ENOEXEC).
"""

from __future__ import annotations

import errno
import math
import struct
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np

from cfkit.sim.cf_planner import Segment

if TYPE_CHECKING:
    from cfkit.sim.crazyflie import SimCrazyflie

HL_SET_GROUP_MASK, HL_STOP, HL_GO_TO, HL_TAKEOFF_2, HL_LAND_2 = 0, 3, 4, 7, 8
HL_TAKEOFF_VEL, HL_LAND_VEL, HL_GO_TO_2 = 9, 10, 12
KNOWN_COMMANDS = (HL_STOP, HL_GO_TO, HL_TAKEOFF_2, HL_LAND_2, HL_TAKEOFF_VEL, HL_LAND_VEL, HL_GO_TO_2)


class HlState(IntEnum):
    """The high-level planner (`planner.h`): idle (stopped, no setpoints), flying, landing."""

    IDLE = 0
    FLYING = 1
    LANDING = 2


class HighLevelCommander:
    """The planner of one simulated Crazyflie (see the module docstring).

    `boot()` sets the power-on state; the firmware calls it at every (re)boot.

    Args:
        firmware: the firmware it commands.
    """

    def __init__(self, firmware: SimCrazyflie):
        self.fw = firmware

    def boot(self) -> None:
        """Power-on: idle, no plan."""
        self.segment: Segment | None = None
        self.state = HlState.IDLE

    def stop(self) -> None:
        """Idle, the plan dropped."""
        self.state = HlState.IDLE
        self.segment = None

    def plan(self, state: HlState, goal: np.ndarray, yaw: float, duration: float, linear: bool = False) -> None:
        """A new segment from where the plan (or else the estimate) is now to `goal`; the planner takes over."""
        fw = self.fw
        s = fw.dynamics.state
        now = fw.world.time_s
        if self.segment is not None:
            now_goal = self.segment.evaluate(now)
            start, velocity, start_yaw = now_goal.position, now_goal.velocity, now_goal.yaw
        else:
            start, velocity, start_yaw = fw.estimated_position(), s.velocity.copy(), s.yaw
        acceleration = np.zeros(3) if linear else s.acceleration.copy()
        self.segment = Segment(now, duration, start, velocity, acceleration, start_yaw, goal, yaw, linear=linear)
        self.state = state
        fw.setpoints.planned()

    def run(self, now_s: float) -> None:
        """Every cycle: the stabilizer pulls the segment's setpoint; a finished landing stops the motors."""
        if self.segment is None:
            return
        if not self.fw.motors.on:
            self.stop()
            return
        self.fw.setpoints.pulled()  # a setpoint every cycle: no watchdog while the planner flies
        goal = self.segment.evaluate(now_s)
        self.fw.setpoints.track(goal.position, goal.yaw, goal.velocity)
        if self.state == HlState.LANDING and self.segment.finished(now_s):
            self.stop()
            self.fw.motors.cut()

    def handle(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        """A request on port 8; returns `(channel, payload)` replies."""
        if channel != 0:
            return []
        err = self._command(data[0], data)
        head = (data[:3] + b"\0\0")[:3]
        return [(0, head + bytes([err]))]

    def _in_group(self, mask: int) -> bool:
        return mask == 0 or bool(mask & int(self.fw.params["hlCommander.groupmask"]))

    def _command(self, cmd: int, data: bytes) -> int:
        fw = self.fw
        if cmd == HL_SET_GROUP_MASK:
            fw.params.set_quietly("hlCommander.groupmask", data[1])
            return 0
        if cmd not in KNOWN_COMMANDS:
            return errno.ENOEXEC
        if not self._in_group(data[1]):
            return 0
        if cmd == HL_STOP:
            self.stop()
            fw.motors.cut()
            return 0
        if fw.setpoints.priority:
            return errno.EBUSY  # streamed setpoints hold the priority until notify-setpoint-stop
        if cmd in (HL_TAKEOFF_2, HL_LAND_2):
            height, yaw, use_current, duration = struct.unpack("<ff?f", data[2:15])
            return self._takeoff_or_land(cmd == HL_TAKEOFF_2, height, None if use_current else yaw, duration)
        if cmd in (HL_TAKEOFF_VEL, HL_LAND_VEL):
            height, relative, yaw, use_current, speed = struct.unpack("<f?f?f", data[2:16])
            start_z = self.plan_position()[2]
            goal = start_z + height if relative else height
            duration = abs(goal - start_z) / speed if speed > 0 else float("nan")
            return self._takeoff_or_land(cmd == HL_TAKEOFF_VEL, goal, None if use_current else yaw, duration)
        if cmd == HL_GO_TO:
            relative, x, y, z, yaw, duration = struct.unpack("<?fffff", data[2:23])
            linear = False
        else:
            relative, linear, x, y, z, yaw, duration = struct.unpack("<??fffff", data[2:24])
        if self.state == HlState.IDLE or not fw.motors.on:
            return errno.EPERM  # the planner only moves a drone it is flying
        goal = np.array([x, y, z], dtype=float)
        if relative:
            goal = goal + self.plan_position()
            yaw = yaw + self.plan_yaw()
        if not (np.all(np.isfinite(goal)) and math.isfinite(yaw) and math.isfinite(duration)):
            return errno.EINVAL
        self.plan(HlState.FLYING, goal, yaw, duration, linear=linear)
        return 0

    def _takeoff_or_land(self, takeoff: bool, height: float, yaw: float | None, duration: float) -> int:
        if not (math.isfinite(height) and math.isfinite(duration) and (yaw is None or math.isfinite(yaw))):
            return errno.EINVAL
        motors = self.fw.motors
        if takeoff:
            if self.state != HlState.IDLE and motors.on:
                return errno.EPERM  # already flying: `plan_takeoff` refuses
            if not motors.start():
                return errno.EPERM  # not armed, locked or crashed: the supervisor keeps the motors off
        elif self.state == HlState.IDLE or not motors.on:
            return errno.EPERM
        goal = self.plan_position()
        goal[2] = height
        self.plan(HlState.FLYING if takeoff else HlState.LANDING, goal,
                  self.plan_yaw() if yaw is None else yaw, duration)
        return 0

    def plan_position(self) -> np.ndarray:
        """Where the plan is now (a copy), or else the estimate."""
        if self.segment is not None:
            return self.segment.evaluate(self.fw.world.time_s).position.copy()
        return self.fw.estimated_position()

    def plan_yaw(self) -> float:
        """The plan's yaw now, or else the drone's, rad."""
        if self.segment is not None:
            return self.segment.evaluate(self.fw.world.time_s).yaw
        return self.fw.dynamics.state.yaw
