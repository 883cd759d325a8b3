"""`serial://` links: cflib's own serial driver (CPX over a UART, through pyserial), registered on demand.

`cflib.crtp.init_drivers()` leaves the serial driver out unless asked, so `cfkit.io.crazyflie` registers it
when a `serial://` URI is opened. cflib's driver names a port as pyserial's port list does (`serial://ttyUSB0`,
`serial://ttyAMA0`); that list holds only the ports the kernel reports as hardware, so this subclass also
takes a device path (`serial:///dev/ttyUSB0`, or a pseudo-terminal such as the simulator's `serial:///dev/pts/3`).
Everything else (framing, CPX, the receive thread, pyserial) is cflib's.
"""

from __future__ import annotations

import os
import stat

import cflib.crtp
from cflib.crtp.serialdriver import SerialDriver as CflibSerialDriver

SCHEME = "serial://"


def _is_char_device(path: str) -> bool:
    try:
        return stat.S_ISCHR(os.stat(path).st_mode)
    except OSError:
        return False


class SerialDriver(CflibSerialDriver):
    """cflib's serial driver that also opens a port by its device path."""

    def __init__(self) -> None:
        super().__init__()
        self._device_path = ""

    def connect(self, uri, linkQualityCallback, linkErrorCallback):
        """Open `uri` as cflib does; a path that is no serial device is refused by name."""
        name = uri[len(SCHEME):] if uri.startswith(SCHEME) else ""
        self._device_path = name if name.startswith("/") else ""
        if self._device_path and not _is_char_device(self._device_path):
            raise Exception(f"no serial port at {self._device_path}")  # cflib reports what a driver raises
        super().connect(uri, linkQualityCallback, linkErrorCallback)

    def get_devices(self) -> dict[str, str]:
        """pyserial's ports by name, plus the device path the URI names."""
        devices = super().get_devices()
        if self._device_path:
            devices.setdefault(self._device_path, self._device_path)
        return devices


def register_driver() -> None:
    """Add the serial driver to cflib's drivers (once; `cfkit.io.crazyflie.ensure_drivers` calls it)."""
    if SerialDriver not in cflib.crtp.CLASSES:
        cflib.crtp.CLASSES.append(SerialDriver)
