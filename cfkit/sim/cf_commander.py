"""The setpoint ports of the simulated Crazyflie: 3 (roll, pitch, yaw rate, thrust) and 7 (generic setpoints).

`Commander` decodes what cflib's `Commander` sends, as `crtp_commander_rpyt.c` and
`crtp_commander_generic.c` do, and hands each setpoint to `Setpoints` (priority, watchdog, controller). Neither
port replies. On 7:1, notify-setpoint-stop gives the priority back to the high-level commander.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING

import numpy as np

from cfkit.geometry.transforms import quat_to_euler
from cfkit.sim.cf_setpoints import Stream
from cfkit.sim.crtp import decompress_quaternion

if TYPE_CHECKING:
    from cfkit.sim.crazyflie import SimCrazyflie


class Commander:
    """The setpoint ports of one simulated Crazyflie (see the module docstring).

    Args:
        firmware: the firmware whose `setpoints` take the decoded setpoints.
    """

    def __init__(self, firmware: SimCrazyflie):
        self.fw = firmware

    def rpyt(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        """Port 3: the legacy roll, pitch, yaw rate and thrust setpoint."""
        if channel == 0:
            roll, pitch, yaw_rate, thrust = struct.unpack("<fffH", data[:14])
            self.fw.setpoints.attitude(roll, pitch, yaw_rate, thrust)
        return []

    def generic(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        """Port 7: generic setpoints (channel 0) and meta commands (channel 1)."""
        sp = self.fw.setpoints
        if channel == 1:
            if data[0] == 0:  # notify-setpoint-stop: hand control back to the high-level commander
                sp.relax_priority()
            return []
        if channel != 0:
            return []
        kind, body = data[0], data[1:]
        yaw_now = self.fw.dynamics.state.yaw
        if kind == 0:
            sp.stop()
        elif kind in (1, 8):  # velocity world (1: legacy, yaw rate negated by the firmware)
            vx, vy, vz, rate = struct.unpack("<ffff", body[:16])
            rate = -rate if kind == 1 else rate
            sp.rate("velocity", np.array([vx, vy, vz]), rate)
        elif kind in (5, 10):  # hover: body-frame vx, vy, yaw rate, absolute height
            vx, vy, rate, z = struct.unpack("<ffff", body[:16])
            rate = -rate if kind == 5 else rate
            c, s = math.cos(yaw_now), math.sin(yaw_now)
            sp.rate("hover", np.array([c * vx - s * vy, s * vx + c * vy, 0.0]), rate, height=z)
        elif kind == 6:  # full state: mm, mm/s, mm/s^2, compressed quaternion, rates
            values = struct.unpack("<hhhhhhhhhIhhh", body[:28])
            q = decompress_quaternion(values[9])
            yaw = float(quat_to_euler(np.array(q))[2])
            pos = np.array(values[0:3]) / 1000.0
            vel = np.array(values[3:6]) / 1000.0
            sp.set(Stream("position", pos, vel, yaw))
        elif kind == 7:  # position (yaw in degrees, absolute)
            x, y, z, yaw_deg = struct.unpack("<ffff", body[:16])
            sp.set(Stream("position", np.array([x, y, z]), np.zeros(3), math.radians(yaw_deg)))
        elif kind in (2, 9):  # z distance: roll, pitch, yaw rate, height
            roll, pitch, rate, z = struct.unpack("<ffff", body[:16])
            sp.attitude(roll, pitch, -rate if kind == 2 else rate, None, height=z)
        elif kind == 4:  # altitude hold: roll, pitch, yaw rate, z velocity
            roll, pitch, rate, vz = struct.unpack("<ffff", body[:16])
            sp.attitude(roll, pitch, rate, None, vz=vz)
        elif kind == 11:  # manual: roll, pitch, yaw rate, thrust, rate flag
            roll, pitch, rate, thrust, _ = struct.unpack("<fffHB", body[:15])
            sp.attitude(roll, pitch, rate, thrust)
        else:  # the firmware zeroes the setpoint before decoding: an unknown type stops the motors
            sp.stop()
        return []
