"""The localization port (6) of the simulated Crazyflie, as `crtp_localization_service.c` takes it.

`Localization` owns the latest external pose (what the `locSrv` logs show) and how many arrived, and feeds
each to the state estimate: 6:0 external positions, 6:1 generic commands (an external pose, packed poses of
several drones, emergency stop and its watchdog), 6:2 packed positions. Packed entries for another radio id
are ignored; a non-finite position counts as malformed. The port never replies.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

import numpy as np

from cfkit.sim.crtp import decompress_quaternion

if TYPE_CHECKING:
    from cfkit.sim.crazyflie import SimCrazyflie

LOC_EMERGENCY_STOP, LOC_EMERGENCY_STOP_WATCHDOG, LOC_EXT_POSE, LOC_EXT_POSE_PACKED = 3, 4, 8, 9


class Localization:
    """The localization service of one simulated Crazyflie (see the module docstring).

    `boot()` sets the power-on state; the firmware calls it at every (re)boot.

    Args:
        firmware: the firmware whose estimator takes the poses.
    """

    def __init__(self, firmware: SimCrazyflie):
        self.fw = firmware

    def boot(self) -> None:
        """Power-on: no external pose yet."""
        self.position = np.full(3, np.nan)
        self.quaternion = np.array([0.0, 0.0, 0.0, 1.0])
        self.count = 0

    def handle(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        """A packet on port 6 (no replies)."""
        radio_id = self.fw.config.radio_id
        if channel == 0:
            self._pose(np.array(struct.unpack("<fff", data[:12])), None)
        elif channel == 1:
            kind = data[0]
            if kind == LOC_EXT_POSE:
                values = struct.unpack("<7f", data[1:29])
                self._pose(np.array(values[:3]), np.array(values[3:]))
            elif kind == LOC_EXT_POSE_PACKED:
                for i in range(1, len(data) - 10, 11):
                    ident, x, y, z, q = struct.unpack_from("<BhhhI", data, i)
                    if ident == radio_id:
                        self._pose(np.array([x, y, z]) / 1000.0, np.array(decompress_quaternion(q)))
            elif kind == LOC_EMERGENCY_STOP:
                self.fw.supervisor.emergency_stop("localization emergency stop")
            elif kind == LOC_EMERGENCY_STOP_WATCHDOG:
                self.fw.supervisor.kick_estop_watchdog()
        elif channel == 2:  # packed positions
            for i in range(0, len(data) - 6, 7):
                ident, x, y, z = struct.unpack_from("<Bhhh", data, i)
                if ident == radio_id:
                    self._pose(np.array([x, y, z]) / 1000.0, None)
        return []

    def _pose(self, position: np.ndarray, quaternion: np.ndarray | None) -> None:
        fw = self.fw
        if not np.all(np.isfinite(position)):
            fw.malformed += 1
            return
        self.position = position.astype(float)
        if quaternion is not None and np.all(np.isfinite(quaternion)) and np.linalg.norm(quaternion) > 0:
            self.quaternion = quaternion / np.linalg.norm(quaternion)
        self.count += 1
        std = fw.params["locSrv.extPosStdDev"]
        fw.estimator.external_position(position, fw.dynamics.position, std, fw.world.time_s)
