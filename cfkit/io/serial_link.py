"""`serial://` links: cflib's own serial driver (CPX over a UART, through pyserial), registered on demand.

`cflib.crtp.init_drivers()` leaves the serial driver out unless asked, so `cfkit.io.crazyflie` registers it
when a `serial://` URI is opened. cflib's driver names a port as pyserial's port list does (`serial://ttyUSB0`,
`serial://ttyAMA0`); that list holds only the ports the kernel reports as hardware, so this subclass also
takes a device path (`serial:///dev/ttyUSB0`, or a pseudo-terminal such as the simulator's `serial:///dev/pts/3`).
Everything else (framing, CPX, the receive thread, pyserial) is cflib's.

cflib's serial path `print()`s each step of its connect, and its CPX thread a traceback when the port closes
under its read: `QuietThreads` sends what those threads print to the debug log, so a command's output (a live
table, a summary) stays readable; other threads print as before.
"""

from __future__ import annotations

import logging
import os
import stat
import sys
import threading

import cflib.crtp
from cflib.crtp.serialdriver import SerialDriver as CflibSerialDriver

SCHEME = "serial://"

log = logging.getLogger(__name__)
CLOSE_JOIN_S = 1.0  # how long close() waits for cflib's CPX thread, which prints as it ends


class QuietThreads:
    """A stand-in for `sys.stdout` while serial links are open: what the listed threads write goes to the debug
    log, the rest to the stdout it replaced."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.threads: set[int] = set()

    def write(self, text: str) -> int:
        if threading.get_ident() in self.threads:
            if text.strip():
                log.debug("cflib: %s", text.rstrip())
            return len(text)
        return self.stream.write(text)

    def __getattr__(self, name: str):
        return getattr(self.stream, name)


_quiet_lock = threading.Lock()
_quiet: QuietThreads | None = None


def _hush(*idents: int | None) -> None:
    global _quiet
    with _quiet_lock:
        if _quiet is None or sys.stdout is not _quiet:
            _quiet = QuietThreads(sys.stdout)
            sys.stdout = _quiet
        _quiet.threads.update(i for i in idents if i is not None)


def _unhush(*idents: int | None) -> None:
    global _quiet
    with _quiet_lock:
        if _quiet is None:
            return
        _quiet.threads.difference_update(idents)
        if not _quiet.threads and sys.stdout is _quiet:
            sys.stdout = _quiet.stream
            _quiet = None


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
        me = threading.get_ident()
        _hush(me)
        try:
            super().connect(uri, linkQualityCallback, linkErrorCallback)
            _hush(self._router_ident())
        finally:
            _unhush(me)

    def _router_ident(self) -> int | None:
        router = getattr(getattr(self, "cpx", None), "_router", None)
        return router.ident if router is not None else None

    def close(self) -> None:
        """cflib's close, and a short wait for its CPX thread (quietly: it prints a traceback as it ends)."""
        router = getattr(getattr(self, "cpx", None), "_router", None)
        me = threading.get_ident()
        _hush(me)
        try:
            super().close()
            if router is not None:
                router.join(CLOSE_JOIN_S)
        finally:
            _unhush(me, router.ident if router is not None else None)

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
