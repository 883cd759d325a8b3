"""A simulated Crazyflie on a pseudo-terminal: stock cflib connects with `serial:///dev/pts/N`.

The wire format is the one cflib's serial driver speaks (`cflib.crtp.serialdriver` over
`cflib.cpx.transports.UARTTransport`): CPX packets in UART frames

    0xFF, length, CPX header (2 bytes) + data, XOR of every byte before it

where a frame of length 0 (`0xFF 0x00`, no checksum) is the sync / clear-to-send each side sends after every frame
it receives. A CRTP packet travels as the data of a CPX packet of function CRTP (3), host -> STM32 and back; the
host's two SYSTEM packets at connect (switch the link bridge to CPX, force the client connected) need no answer.
The client waits for a sync before its first frame and for a clear-to-send before each further one, so the server
sends one after each frame it reads and, as the firmware does while idle, one every `SYNC_PERIOD_S`.

The CRTP packets go to the same `SimCrazyflie` the UDP server (`crtp_server.py`) serves; its replies and
unsolicited log data come back framed. Malformed bytes (bad checksums, oversized or foreign frames, noise) are
dropped and counted; they never stop the serving thread.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from cfkit.sim.crazyflie import SimCrazyflie
from cfkit.sim.health import ServiceHealth
from cfkit.sim.pty_port import PtyPort

logger = logging.getLogger(__name__)

START = 0xFF
SYNC = bytes([START, 0x00])
MTU = 100  # cflib's UARTTransport refuses larger frames; so does this side
SYNC_PERIOD_S = 0.1

# CPX routing (cflib.cpx): targets and functions, version 0
CPX_STM32, CPX_HOST = 1, 3
CPX_SYSTEM, CPX_CRTP = 1, 3


def _xor(data: bytes) -> int:
    checksum = 0
    for byte in data:
        checksum ^= byte
    return checksum


def frame(cpx_wire: bytes) -> bytes:
    """One UART frame around a CPX packet's wire bytes (header and data)."""
    head = bytes([START, len(cpx_wire)]) + cpx_wire
    return head + bytes([_xor(head)])


def crtp_frame(raw: bytes) -> bytes:
    """The UART frame of one CRTP packet from the STM32 to the host."""
    return frame(bytes([(CPX_STM32 << 3) | CPX_HOST, CPX_CRTP]) + raw)


@dataclass
class UartCounters:
    """What a deframer saw: good frames, syncs, and what it dropped."""

    frames: int = 0
    syncs: int = 0
    bad_checksum: int = 0
    oversized: int = 0
    skipped_bytes: int = 0


class UartDeframer:
    """CPX UART frames from a byte stream with noise in it.

    A frame whose checksum fails is dropped and the search for the next start byte resumes just after its start
    byte, so a stray 0xFF in noise costs at most the frame it swallowed. Frames longer than `MTU` are dropped
    likewise. `feed` returns, in order, `None` for each sync / clear-to-send and the CPX wire bytes of each good
    frame.
    """

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.counters = UartCounters()

    def feed(self, data: bytes) -> list[bytes | None]:
        """Consume bytes; returns the syncs (None) and frames they completed."""
        self.buffer.extend(data)
        out: list[bytes | None] = []
        buf, counters = self.buffer, self.counters
        while buf:
            if buf[0] != START:
                skip = buf.find(START)
                skip = len(buf) if skip < 0 else skip
                counters.skipped_bytes += skip
                del buf[:skip]
                continue
            if len(buf) < 2:
                break
            size = buf[1]
            if size == 0:
                counters.syncs += 1
                out.append(None)
                del buf[:2]
                continue
            if size > MTU:
                counters.oversized += 1
                counters.skipped_bytes += 1
                del buf[:1]
                continue
            if len(buf) < size + 3:
                break
            if _xor(buf[: size + 2]) != buf[size + 2]:
                counters.bad_checksum += 1
                counters.skipped_bytes += 1
                del buf[:1]
                continue
            counters.frames += 1
            out.append(bytes(buf[2 : size + 2]))
            del buf[: size + 3]
        return out


class CrtpSerialServer:
    """One simulated Crazyflie on one pseudo-terminal (see the module docstring).

    Attributes:
        uri: `serial:///dev/pts/N`, once started.
        deframer: its counters say what arrived and what was dropped.
        foreign: CPX packets that were not CRTP or SYSTEM, or not CPX version 0 (dropped).

    Args:
        crazyflie: the firmware that answers.
    """

    def __init__(self, crazyflie: SimCrazyflie):
        self.crazyflie = crazyflie
        self.deframer = UartDeframer()
        self.foreign = 0
        self.sent = 0
        self._port: PtyPort | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._stopping = threading.Lock()
        self.health = ServiceHealth(f"the simulated {crazyflie.role} Crazyflie's serial server", self.stop)

    @property
    def uri(self) -> str:
        if self._port is None:
            raise RuntimeError("server not started")
        return self._port.uri

    @property
    def malformed(self) -> int:
        """Frames and bytes dropped on this port, plus the packets the firmware dropped as malformed."""
        c = self.deframer.counters
        return c.bad_checksum + c.oversized + c.skipped_bytes + self.foreign + self.crazyflie.malformed

    def check(self) -> None:
        """Raise `ServiceFailed` if the server stopped on an unexpected error."""
        self.health.check()

    def start(self) -> None:
        self._port = PtyPort()
        self._stop.clear()
        self.crazyflie.attach(self._send)
        self._thread = self.health.thread(self._serve, "cfkit-sim-serial")

    def stop(self) -> None:
        """Close the pseudo-terminal (idempotent): a connected cflib sees the port go away."""
        with self._stopping:
            self.crazyflie.detach(self._send)
            self._stop.set()
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join(2.0)
            self._thread = None
            if self._port is not None:
                self._port.close()
                self._port = None

    def __enter__(self) -> CrtpSerialServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _serve(self) -> None:
        port = self._port
        assert port is not None
        next_sync = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_sync:
                port.write(SYNC)  # a client that (re)opens the port waits for one before it sends
                next_sync = now + SYNC_PERIOD_S
            before = self.deframer.counters.bad_checksum
            for item in self.deframer.feed(port.read(SYNC_PERIOD_S)):
                if item is not None:
                    port.write(SYNC)  # clear to send the next frame
                    self._handle(item)
            if self.deframer.counters.bad_checksum > before:
                port.write(SYNC)  # the client waits for one after a frame we dropped, too

    def _handle(self, wire: bytes) -> None:
        if len(wire) < 2 or wire[1] >> 6 != 0:
            self.foreign += 1
            return
        function = wire[1] & 0x3F
        if function == CPX_CRTP and len(wire) > 2:
            for reply in self.crazyflie.receive(wire[2:]):  # never raises on a malformed packet: drops and counts
                self._send(reply)
        elif function != CPX_SYSTEM:
            self.foreign += 1

    def _send(self, raw: bytes) -> None:
        port = self._port
        if port is not None:
            port.write(crtp_frame(raw))
            self.sent += 1
