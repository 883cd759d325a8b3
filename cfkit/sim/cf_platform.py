"""The housekeeping ports of the simulated Crazyflie: link control (15), platform (13) and memory (4).

Link control echoes cflib's latency pings (15:0) and names the source "Bitcraze Crazyflie" (15:1), which
cflib checks. The platform port reports the protocol version, firmware tag and device type (13:1) and takes
the legacy arming and crash-recovery requests of protocol < 12 clients (13:0). The simulated drone has no
memories: the memory port says so (4:0) and fails every read and write (EIO).
"""

from __future__ import annotations

import errno
import struct
from typing import TYPE_CHECKING

from cfkit.sim.crtp import MAX_PAYLOAD

if TYPE_CHECKING:
    from cfkit.sim.crazyflie import SimCrazyflie

PROTOCOL_VERSION = 12  # firmware 2026.04 and 2026.08 (`crtp.h`); cflib uses the supervisor port from 12 on
FIRMWARE_TAG = "2026.08"
DEVICE_TYPE = "CF21"
LINK_SOURCE = b"Bitcraze Crazyflie".ljust(MAX_PAYLOAD, b"\0")


def link(channel: int, data: bytes) -> list[tuple[int, bytes]]:
    """Port 15: echo (0) and source (1); sink (2) and null (3) get no reply."""
    if channel == 0:
        return [(0, data)]
    if channel == 1:
        return [(1, LINK_SOURCE)]
    return []


def memory(channel: int, data: bytes) -> list[tuple[int, bytes]]:
    """Port 4: no memories (0), and a read (1) or write (2) of one that does not exist fails."""
    if channel == 0 and data[0] == 1:
        return [(0, bytes([1, 0]))]
    if channel in (1, 2):
        return [(channel, data[:5] + bytes([errno.EIO]))] if len(data) >= 5 else []
    return []


class Platform:
    """Port 13 of one simulated Crazyflie.

    Args:
        firmware: the firmware whose supervisor takes the legacy arming requests.
    """

    def __init__(self, firmware: SimCrazyflie):
        self.fw = firmware

    def handle(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        """Version queries (1) and legacy platform commands (0)."""
        cmd = data[0] if channel in (0, 1) else None
        if channel == 1:
            if cmd == 0:
                return [(1, struct.pack("<Bi", 0, PROTOCOL_VERSION))]
            if cmd == 1:
                return [(1, bytes([1]) + FIRMWARE_TAG.encode())]
            if cmd == 2:
                return [(1, bytes([2]) + DEVICE_TYPE.encode())]
            return []
        if channel == 0:
            if cmd == 1:  # legacy arming request
                self.fw.supervisor.request_arming(bool(data[1]))
            elif cmd == 2:
                pass  # legacy crash recovery: nothing crashes here
            elif cmd not in (0, 3):
                return []
            return [(0, data)]
        return []
