"""`cfkit console`: the GAP8's UART, read with pyserial: its per-frame result messages and its printf lines.

During onboard tracking the GAP8 sends each frame's 16-byte result (`cfkit.deploy.message`) to the STM32 over
its UART and `printf`s debug lines on the same wire (`firmware_app/gap8/app/main.c`). A USB-serial adapter on
the AI-deck's UART shows both; `ConsoleParser` tells them apart: a byte that starts no message (not the magic
0xCF) while no message is in progress belongs to a text line, ended by `\\n` (at most `MAX_LINE` bytes); a
message is parsed by the firmware's own algorithm (`message.StreamParser`), which resynchronises on the next
magic after garbage or a bad CRC. Bytes that are neither a good message nor a line of printable UTF-8 text are
dropped and counted.

`read_console` logs both to MCAP with the host's receive time (`/gap8/result` as `cfkit.Prediction`,
`/gap8/console` as `foxglove.Log`) through the recording writer, so the file is crash-safe like a recording
and ends with a `cfkit.console` metadata record of the counts.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from cfkit.deploy.message import MAGIC, ResultMessage, StreamParser
from cfkit.errors import ConfigError, LinkLost

DEFAULT_BAUD = 115200  # the AI-deck's GAP8 UART console
MAX_LINE = 512  # bytes: a longer run without a newline is no printf line
CONSOLE_NAME = "gap8"
METADATA_NAME = "cfkit.console"

Event = ResultMessage | str  # what the parser yields: a decoded message, or a text line


class ConsoleParser:
    """Result messages and text lines from the GAP8's UART bytes (see the module docstring)."""

    def __init__(self) -> None:
        self.results = StreamParser()
        self.lines = 0
        self.bad_text_bytes = 0
        self._line = bytearray()
        self._overlong = False  # the line in progress passed MAX_LINE: dropped up to its newline

    @property
    def messages(self) -> int:
        """Good result messages so far."""
        return self.results.messages

    @property
    def malformed_bytes(self) -> int:
        """Bytes dropped: resynchronising, inside messages with a bad CRC, and in lines that are no text."""
        return self.results.skipped_bytes + self.bad_text_bytes

    def feed(self, data: bytes) -> list[Event]:
        """Consume bytes; returns the messages and lines they completed, in order."""
        out: list[Event] = []
        for byte in data:
            if self.results.buffer or byte == MAGIC:
                out += self.results.feed(bytes([byte]))
                continue
            if byte == 0x0A:
                self._end_line(out)
            elif self._overlong:
                self.bad_text_bytes += 1
            else:
                self._line.append(byte)
                if len(self._line) >= MAX_LINE:
                    self._drop_line()
                    self._overlong = True
        return out

    def _end_line(self, out: list[Event]) -> None:
        if self._overlong:
            self._overlong = False
            return
        try:
            text = self._line.decode("utf-8").rstrip("\r")
        except UnicodeDecodeError:
            self._drop_line()
            return
        if any(ch < " " and ch != "\t" for ch in text):
            self._drop_line()
            return
        self._line.clear()
        if text:
            self.lines += 1
            out.append(text)

    def _drop_line(self) -> None:
        self.bad_text_bytes += len(self._line)
        self._line.clear()


@dataclass(frozen=True)
class ConsoleSummary:
    """What a console session read."""

    messages: int
    lines: int
    malformed_bytes: int
    bad_crc: int
    seconds: float


def describe(event: Event) -> str:
    """One printed line per event."""
    if isinstance(event, str):
        return event
    return (f"frame {event.frame_id}  u {event.u_px:.2f}  v {event.v_px:.2f}  led {event.led_probability:.3f}  "
            f"confidence {event.confidence:.3f}")


def open_port(port: str, baud: int = DEFAULT_BAUD):
    """The serial port, opened with pyserial (a 0.1 s read timeout, so a reader notices a stop request).

    Raises:
        ConfigError: it does not open (no such device, busy, not a serial port, a bad baud rate).
    """
    import serial

    try:
        return serial.Serial(port, baud, timeout=0.1)
    except (serial.SerialException, ValueError) as exc:
        raise ConfigError(f"cannot open the serial port {port} at {baud} baud: {exc}") from None


def _writer(out: Path, port: str, baud: int):
    from cfkit.geometry.camera import CameraCalibration
    from cfkit.geometry.frames import camera_extrinsics
    from cfkit.io.recording import RecordingWriter, SequenceMetadata

    metadata = SequenceMetadata(
        sequence_id=out.stem, exposure="", led_mode="", seed=0, simulated=False,
        calibration=CameraCalibration.aideck(), T_body_camera=camera_extrinsics(),
        created_utc=datetime.now(UTC).isoformat(timespec="seconds"),
        extra={"source": "cfkit console", "port": port, "baud": str(baud)},
    )
    return RecordingWriter(out, metadata)


def _log(writer, event: Event, now_ns: int) -> None:
    """One event into the MCAP file, stamped with the host's receive time."""
    from cfkit.io.recording import TOPIC_GAP8_CONSOLE, TOPIC_GAP8_RESULT, log_message, prediction_message

    if isinstance(event, str):
        writer.write(TOPIC_GAP8_CONSOLE, log_message(event, CONSOLE_NAME, now_ns), now_ns, now_ns)
    else:
        writer.write(TOPIC_GAP8_RESULT, prediction_message(
            event.frame_id, event.u_px, event.v_px, event.confidence, event.led_probability, CONSOLE_NAME, 0.0,
            now_ns), now_ns, now_ns, sequence=event.frame_id)


def _counts(parser: ConsoleParser) -> dict[str, int]:
    return {"messages": parser.messages, "lines": parser.lines, "malformed_bytes": parser.malformed_bytes,
            "bad_crc": parser.results.bad_crc}


def _pump(device, parser: ConsoleParser, writer, on_event: Callable[[Event], None] | None,
          done: Callable[[], bool], clock: Callable[[], int]) -> str:
    """Read `device` until `done()`; each event to `writer` (if any) and `on_event`. Returns why the port was
    lost ("" if it was not)."""
    while not done():
        try:
            data = device.read(4096)
        except OSError as exc:  # serial.SerialException among them: the adapter was unplugged
            return str(exc) or type(exc).__name__
        if not data:
            continue
        now_ns = clock()
        for event in parser.feed(data):
            if writer is not None:
                _log(writer, event, now_ns)
            if on_event is not None:
                on_event(event)
    return ""


def read_console(port: str, baud: int = DEFAULT_BAUD, out: str | Path | None = None,
                 on_event: Callable[[Event], None] | None = None, stop: threading.Event | None = None,
                 seconds: float | None = None, clock: Callable[[], int] = time.time_ns) -> ConsoleSummary:
    """Read the GAP8's UART until `stop` is set or `seconds` pass; log to `out` (MCAP) when given.

    Args:
        port: the serial device (`/dev/ttyUSB0`, a pseudo-terminal, anything pyserial opens).
        baud: its rate.
        out: the MCAP file to write (must not exist); None: print only.
        on_event: called with each message and line as it completes.
        stop: ends the session when set (Ctrl-C).
        seconds: ends it after this long; None: until `stop`.
        clock: host time, ns (each event is stamped with the time of the read that completed it).

    Raises:
        ConfigError: the port does not open.
        OutputError: `out` exists or cannot be written.
        LinkLost: the port went away (what was read is in `out`, finished).
    """
    parser = ConsoleParser()
    began = time.monotonic()

    def done() -> bool:
        return (stop is not None and stop.is_set()) or (seconds is not None and time.monotonic() - began >= seconds)

    with open_port(port, baud) as device:  # before the file: a port that does not open leaves nothing behind
        writer = _writer(Path(out), port, baud) if out is not None else None
        if writer is not None:
            writer.open()
        try:
            lost = _pump(device, parser, writer, on_event, done, clock)
            if writer is not None:
                writer.add_metadata(METADATA_NAME, _counts(parser))
        finally:
            if writer is not None:
                writer.close()
    if lost:
        raise LinkLost("GAP8 console", port, lost)
    return ConsoleSummary(parser.messages, parser.lines, parser.malformed_bytes, parser.results.bad_crc,
                          time.monotonic() - began)


class ConsoleTap:
    """The GAP8's UART read into a flight's recording on a thread of its own (`cfkit fly-track --gap8-console`).

    The port is opened by the caller before any link (a wrong port fails at once); `start` begins reading into
    the writer, `stop` ends it and adds the counts as the `cfkit.console` metadata record. A port that goes away
    mid-flight ends the reading with a warning, never the flight: the console is a witness, not a link.

    Args:
        device: the open port (`open_port`).
        clock: host time, ns (the recording's clock).
    """

    def __init__(self, device, clock: Callable[[], int] = time.time_ns):
        self.device = device
        self.clock = clock
        self.parser = ConsoleParser()
        self.lost = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer = None

    def start(self, writer) -> None:
        """Read into `writer` (an open `RecordingWriter`) until `stop`."""
        self._writer = writer
        self._thread = threading.Thread(target=self._run, name="cfkit-gap8-console", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import logging

        self.lost = _pump(self.device, self.parser, self._writer, None, self._stop.is_set, self.clock)
        if self.lost:
            logging.getLogger(__name__).warning("the GAP8 console went away: %s", self.lost)

    def stop(self) -> dict[str, int]:
        """End the reading (idempotent; within the port's 0.1 s read timeout) and record the counts."""
        self._stop.set()
        if self._thread is None:
            return _counts(self.parser)
        self._thread.join(2.0)
        self._thread = None
        counts = _counts(self.parser)
        self._writer.add_metadata(METADATA_NAME, {**counts, "lost": self.lost})
        return counts
