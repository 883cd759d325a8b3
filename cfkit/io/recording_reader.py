"""The tolerant MCAP reader every stage uses, plus `info` and `recover`.

A clean file (summary and footer present, the summary passing its CRC) is read through its index. A cut-off one
(crash, power loss, full disk) is read record by record up to the break; `Recording.truncated` says so and the
reader logs a warning naming the file. Every chunk is checked before use (its sizes against the file and a cap,
its CRC): a corrupt one is skipped with a warning counting the messages it held. Messages come decoded, through
the FileDescriptorSets the files carry, so reading needs no generated code.

Over 400 lines: the indexed and the record-by-record reading paths share one chunk parser, one decoder and one
error policy.
"""

from __future__ import annotations

import contextlib
import io
import logging
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame
import zstandard
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.summary import Summary
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from cfkit.errors import InputError, OutputError
from cfkit.io.telemetry import TELEMETRY_SCHEMA, DroneTelemetry, summarize

log = logging.getLogger(__name__)

_MAGIC = b"\x89MCAP0\r\n"
# What damaged bytes make the parsers raise (struct.error is not an McapError; UnicodeDecodeError is a ValueError).
_READ_ERRORS = (McapError, struct.error, EOFError, ValueError, zstandard.ZstdError, RuntimeError)
# cfkit writes chunks of about 1 MiB (one frame more where a frame is larger): a record, or a chunk's uncompressed
# records, claiming more than this is damage, and nothing of that size is ever allocated.
_RECORD_SIZE_LIMIT = 256 << 20


# MCAP record framing (opcode u8, length u64) and the hot records, parsed with struct instead of mcap's
# stream classes: the bulk of a recording is small pose messages, and this is several times faster.
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
_FOOTER = struct.Struct("<BQQQI")  # opcode, length 20, summary start, summary offset start, summary CRC
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END = 0x07, 0x0C, 0x0F
_RECORD_TYPES = {_OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_METADATA: Metadata}


class _Damaged(Exception):
    """A record that cannot be used as it is (the reason is the message); never leaves this module."""


def _parse_record(opcode: int, payload: bytes) -> object:
    if opcode == _OP_MESSAGE:
        channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(payload)
        return Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                       data=payload[_MESSAGE_HEAD.size:])
    return _RECORD_TYPES[opcode].read(ReadDataStream(io.BytesIO(payload)))


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """A chunk's records, never more than its claimed `size` bytes (which the caller has capped)."""
    if compression == "zstd":
        # zstandard sizes its output by the frame's own content size when there is one, whatever the cap.
        content_size = zstandard.frame_content_size(data)
        if content_size not in (size, -1):
            raise _Damaged(f"its zstd frame holds {content_size} bytes, the chunk claims {size}")
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        decompressor = lz4.frame.LZ4FrameDecompressor()
        records = decompressor.decompress(data, max_length=size)
        if not decompressor.eof:
            raise _Damaged(f"its lz4 frame holds more or less than the {size} bytes it claims")
        return records
    if compression:
        raise _Damaged(f"unknown compression {compression!r}")
    return data


def _chunk_data(payload: bytes) -> bytes:
    """The records inside one chunk record, decompressed and checked.

    Raises:
        _Damaged: the chunk's sizes do not fit, it does not decompress, or it fails its CRC.
    """
    try:
        _, _, uncompressed_size, crc, compression_length = _CHUNK_HEAD.unpack_from(payload)
        at = _CHUNK_HEAD.size
        compression = bytes(payload[at:at + compression_length])
        at += compression_length
        (records_length,) = struct.unpack_from("<Q", payload, at)  # also fails where compression_length overran
        compressed = memoryview(payload)[at + 8:at + 8 + records_length]  # a view: chunks are large
        if len(compressed) != records_length:
            raise _Damaged("its sizes do not fit its record")
        if uncompressed_size > _RECORD_SIZE_LIMIT:
            raise _Damaged(f"it claims {uncompressed_size} bytes uncompressed")
        data = _decompress(compression.decode(), compressed, uncompressed_size)
    except _READ_ERRORS as exc:
        raise _Damaged(f"it does not decompress ({exc.__class__.__name__})") from exc
    if len(data) != uncompressed_size:
        raise _Damaged(f"it holds {len(data)} bytes, not the {uncompressed_size} it claims")
    if crc and zlib.crc32(data) != crc:
        raise _Damaged("CRC mismatch")
    return data


def _chunk_records(data: bytes, channel_ids: set[int] | None = None) -> Iterator[object]:
    """Schema, channel and message records of a chunk's `data` (messages only of `channel_ids`, if given).

    Raises:
        _Damaged: a record is damaged, which only a chunk written without a CRC can be; the records before it
            have been yielded by then.
    """
    view = memoryview(data)
    at, end = 0, len(data)
    try:
        while at < end:
            opcode, length = _RECORD_HEAD.unpack_from(view, at)
            at += _RECORD_HEAD.size
            if at + length > end:
                raise EOFError
            if opcode == _OP_MESSAGE:
                channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(view, at)
                if channel_ids is not None and channel_id not in channel_ids:
                    at += length
                    continue
                yield Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                              data=bytes(view[at + _MESSAGE_HEAD.size:at + length]))
            elif opcode in _RECORD_TYPES:
                yield _parse_record(opcode, bytes(view[at:at + length]))
            at += length
    except _READ_ERRORS as exc:
        raise _Damaged(f"a record inside it is damaged ({exc.__class__.__name__})") from exc


def _indexed_messages(data: bytes) -> int | None:
    """How many messages the message index records in `data` list (None: they are not intact)."""
    count, at = 0, 0
    try:
        while at < len(data):
            opcode, length = _RECORD_HEAD.unpack_from(data, at)
            (entries_length,) = struct.unpack_from("<I", data, at + _RECORD_HEAD.size + 2)
            if opcode != _OP_MESSAGE_INDEX or entries_length % 16 or entries_length + 6 > length:
                return None
            count += entries_length // 16
            at += _RECORD_HEAD.size + length
    except struct.error:
        return None
    return count if at == len(data) else None


@dataclass
class RecordedMessage:
    """One message of a recording.

    Attributes:
        topic: channel topic.
        schema_name: protobuf full name (`foxglove.RawImage`, `cfkit.LedState`, ...).
        log_time_ns: host receive time.
        publish_time_ns: source time.
        sequence: MCAP sequence number (the camera's frame counter on the image topic).
        data: the serialized message.
    """

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    _schema: Schema | None = field(default=None, repr=False)
    _decoders: dict | None = field(default=None, repr=False)
    _channel: Channel | None = field(default=None, repr=False)
    _path: Path | None = field(default=None, repr=False)

    def decode(self):
        """The protobuf message, built from the schema the file carries.

        Raises:
            InputError: the message or its schema does not parse (only a file written without CRCs gets here).
        """
        try:
            decoder = self._decoders.get(self._schema.id) if self._decoders is not None else None
            if decoder is None:
                decoder = DecoderFactory().decoder_for("protobuf", self._schema)
                if self._decoders is not None:
                    self._decoders[self._schema.id] = decoder
            return decoder(self.data)
        except (DecodeError, AttributeError, TypeError, *_READ_ERRORS) as exc:  # AttributeError: no schema
            raise InputError(self._path or self.topic, f"a {self.schema_name or 'schemaless'} message on "
                             f"{self.topic} is damaged ({exc.__class__.__name__})") from exc


class Recording:
    """An opened MCAP recording.

    After reading, `corrupt_chunks` (byte offset -> messages lost, None where unknown), `break_offset` and
    `orphaned_messages` (messages whose channel was defined only in a skipped part) say what was skipped.

    Args:
        path: the file.

    Raises:
        InputError: missing, unreadable, empty, not an MCAP file, or cut off before its first record.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, "no such file" if not self.path.exists() else "not a file")
        self.size = self.path.stat().st_size
        if self.size == 0:
            raise InputError(self.path, "empty file (not an MCAP recording)")
        self.corrupt_chunks: dict[int, int | None] = {}
        self.break_offset: int | None = None
        self.orphaned_messages = 0
        self.messages_read = 0
        self._decoders: dict = {}
        self._cut_warned = False
        with self._open() as f:
            head = f.read(len(_MAGIC) + _RECORD_HEAD.size)
            if head[:len(_MAGIC)] != _MAGIC:
                raise InputError(self.path, "not an MCAP file (bad magic bytes)")
            self.summary: Summary | None = self._read_summary(f)
        self.truncated = self.summary is None
        if self.truncated:
            # What follows the magic must be a whole header record, or there is nothing to read at all.
            rest = head[len(_MAGIC):]
            opcode, length = _RECORD_HEAD.unpack(rest) if len(rest) == _RECORD_HEAD.size else (None, 0)
            if opcode != _OP_HEADER or length > self.size - len(head):
                raise InputError(self.path, f"cut off or damaged before its first record ({self.size} bytes): "
                                            "nothing to read")

    @property
    def clean(self) -> bool:
        """Closed properly: summary, indexes and footer present."""
        return not self.truncated

    @property
    def messages_lost(self) -> int | None:
        """Messages known lost in skipped chunks and to lost channels (None: some chunk's count is unknown)."""
        if None in self.corrupt_chunks.values():
            return None
        return sum(self.corrupt_chunks.values()) + self.orphaned_messages

    @contextlib.contextmanager
    def _open(self) -> Iterator[io.BufferedReader]:
        """The file, opened for reading; an OS error (permissions, I/O) becomes the one-line InputError."""
        try:
            with open(self.path, "rb") as f:
                yield f
        except OSError as exc:
            raise InputError(self.path, f"cannot read it ({exc.strerror or exc})") from exc

    def _read_summary(self, f: io.BufferedReader) -> Summary | None:
        """The summary section, or None where there is none, it is cut off or it fails its CRC (logged)."""
        footer_at = self.size - len(_MAGIC) - _FOOTER.size
        if footer_at < len(_MAGIC):
            return None
        f.seek(footer_at)
        tail = f.read(_FOOTER.size + len(_MAGIC))
        opcode, length, summary_start, _, summary_crc = _FOOTER.unpack_from(tail)
        if tail[_FOOTER.size:] != _MAGIC or opcode != _OP_FOOTER or length != _FOOTER.size - _RECORD_HEAD.size:
            return None  # no footer: cut off
        if summary_start == 0:
            return None
        if not len(_MAGIC) <= summary_start <= footer_at:
            log.warning("%s: its footer is damaged: reading it record by record", self.path)
            return None
        if summary_crc:  # the CRC covers the summary and the footer up to the CRC itself
            crc, at, end = 0, summary_start, footer_at + _FOOTER.size - 4
            f.seek(at)
            while at < end:
                block = f.read(min(1 << 20, end - at))
                crc, at = zlib.crc32(block, crc), at + len(block)
            if crc != summary_crc:
                log.warning("%s: its summary fails its CRC: reading it record by record", self.path)
                return None
        try:
            f.seek(0)  # SeekingReader reads the magic where the file stands
            return SeekingReader(f, record_size_limit=self.size).get_summary()
        except _READ_ERRORS:
            log.warning("%s: its summary is damaged: reading it record by record", self.path)
            return None

    def _read_record(self, f: io.BufferedReader, offset: int, opcode: int, length: int | None = None) -> bytes:
        """The payload of the `opcode` record at `offset` (of total `length` if known), checked against the file."""
        if not len(_MAGIC) <= offset <= self.size - _RECORD_HEAD.size:
            raise _Damaged(f"its index points outside the file (byte {offset})")
        f.seek(offset)
        found, payload_length = _RECORD_HEAD.unpack(f.read(_RECORD_HEAD.size))
        if found != opcode or (length is not None and payload_length + _RECORD_HEAD.size != length):
            raise _Damaged("its index does not match the record there")
        return self._read_bytes(f, offset + _RECORD_HEAD.size, payload_length)

    def _read_bytes(self, f: io.BufferedReader, offset: int, length: int) -> bytes:
        if length > min(_RECORD_SIZE_LIMIT, self.size - offset):
            raise _Damaged(f"it claims {length} bytes")
        f.seek(offset)
        return f.read(length)

    def _skip_chunk(self, offset: int, reason: str, lost: int | None) -> None:
        """Count a corrupt chunk and warn, once per chunk however often the file is read."""
        if offset in self.corrupt_chunks:
            return
        self.corrupt_chunks[offset] = lost
        log.warning("%s: skipped a corrupt chunk at byte %d (%s): %s lost", self.path, offset, reason,
                    "an unknown number of messages" if lost is None else f"{lost} messages")

    def metadata(self) -> dict[str, dict[str, str]]:
        """All metadata records, name -> key/value strings."""
        found: dict[str, dict[str, str]] = {}
        records = self._scan() if self.truncated else self._indexed_metadata()
        for record in records:
            if isinstance(record, Metadata):
                found[record.name] = dict(record.metadata)
        return found

    def _indexed_metadata(self) -> Iterator[Metadata]:
        with self._open() as f:
            for index in self.summary.metadata_indexes:
                try:
                    yield _parse_record(_OP_METADATA, self._read_record(f, index.offset, _OP_METADATA, index.length))
                except (_Damaged, *_READ_ERRORS):
                    log.warning("%s: skipped a damaged metadata record at byte %d", self.path, index.offset)

    def messages(self, topics: list[str] | str | None = None) -> Iterator[RecordedMessage]:
        """Messages in file order (which is log-time order for cfkit's own files), optionally of some topics.

        On a cut-off file this stops at the break, logs a warning and sets `break_offset`; corrupt chunks are
        skipped with a warning (`corrupt_chunks`).
        """
        wanted = {topics} if isinstance(topics, str) else set(topics) if topics is not None else None
        if self.truncated or not self.summary.chunk_indexes:  # cut off, or unchunked: read record by record
            yield from self._from_records(self._scan(), wanted)
            return
        ids = None if wanted is None else {c.id for c in self.summary.channels.values() if c.topic in wanted}
        yield from self._from_records(self._indexed(ids), wanted)

    def _indexed(self, ids: set[int] | None) -> Iterator[object]:
        """The summary's schemas and channels, then the records of every intact chunk in file order."""
        yield from self.summary.schemas.values()
        yield from self.summary.channels.values()
        with self._open() as f:
            for index in sorted(self.summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                try:
                    yield from _chunk_records(_chunk_data(self._read_record(f, index.chunk_start_offset, _OP_CHUNK,
                                                                            index.chunk_length)), ids)
                except _Damaged as exc:
                    try:
                        lost = _indexed_messages(self._read_bytes(f, index.chunk_start_offset + index.chunk_length,
                                                                  index.message_index_length))
                    except _Damaged:
                        lost = None
                    self._skip_chunk(index.chunk_start_offset, str(exc), lost)

    def _from_records(self, records: Iterator[object], wanted: set[str] | None) -> Iterator[RecordedMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        orphaned = 0
        for record in records:
            if isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    orphaned += 1
                    continue
                if wanted is not None and channel.topic not in wanted:
                    continue
                schema = schemas.get(channel.schema_id)
                self.messages_read += 1
                yield RecordedMessage(channel.topic, schema.name if schema else "", record.log_time,
                                      record.publish_time, record.sequence, record.data, schema, self._decoders,
                                      channel, self.path)
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
        if orphaned > self.orphaned_messages:
            self.orphaned_messages = orphaned
            log.warning("%s: skipped %d messages whose channel was defined only in a damaged part", self.path,
                        orphaned)

    def _scan(self) -> Iterator[object]:
        """Every schema, channel, metadata and message record up to the end or the first damaged record."""
        offset = len(_MAGIC)
        corrupt: tuple[int, str] | None = None  # the last chunk skipped, waiting for its message indexes' count
        lost: int | None = None
        with self._open() as f:
            f.seek(offset)
            try:
                while True:
                    head = f.read(_RECORD_HEAD.size)
                    if len(head) < _RECORD_HEAD.size:
                        if head:
                            raise EOFError
                        break
                    opcode, length = _RECORD_HEAD.unpack(head)
                    if length > min(_RECORD_SIZE_LIMIT, self.size - offset - _RECORD_HEAD.size):
                        raise EOFError(f"record length {length}")
                    payload = f.read(length)
                    if len(payload) < length:
                        raise EOFError
                    if corrupt is not None and opcode == _OP_MESSAGE_INDEX:
                        indexed = _indexed_messages(head + payload)
                        lost = None if indexed is None else (lost or 0) + indexed
                    elif corrupt is not None:
                        self._skip_chunk(*corrupt, lost)
                        corrupt, lost = None, None
                    if opcode == _OP_CHUNK:
                        try:
                            yield from _chunk_records(_chunk_data(payload))
                        except _Damaged as exc:
                            corrupt = (offset, str(exc))
                    elif opcode in _RECORD_TYPES:
                        yield _parse_record(opcode, payload)
                    elif opcode in (_OP_DATA_END, _OP_FOOTER):  # what follows repeats the data section's records
                        break
                    offset += _RECORD_HEAD.size + length
            except _READ_ERRORS:
                self.break_offset = offset
            if corrupt is not None:
                self._skip_chunk(*corrupt, lost)
        if self._cut_warned or not (self.truncated or self.break_offset is not None):
            return
        self._cut_warned = True
        if self.break_offset is None:
            log.warning("%s is cut off after its data section (no summary): read record by record", self.path)
        else:
            log.warning("%s is cut off (no summary; damaged from about byte %d of %d): read the messages before the "
                        "break", self.path, self.break_offset, self.size)

    def topics(self) -> dict[str, str]:
        """Topic -> schema name (from the summary, or by scanning a cut-off file)."""
        if not self.truncated:
            return {c.topic: self.summary.schemas[c.schema_id].name if c.schema_id in self.summary.schemas else ""
                    for c in self.summary.channels.values()}
        schemas: dict[int, str] = {}
        found: dict[str, str] = {}
        for record in self._scan():
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                found[record.topic] = schemas.get(record.schema_id, "")
        return found


def open_recording(path: str | Path) -> Recording:
    """Open a recording for reading (see `Recording`)."""
    return Recording(path)


@dataclass
class Recovered:
    """What `recover` saved and what it had to leave.

    Attributes:
        saved: messages written.
        cut_off: the source had no usable summary (read up to its break).
        corrupt_chunks: chunks dropped because they failed their checks.
        messages_lost: messages known lost in those chunks (None: unknown).
    """

    saved: int
    cut_off: bool
    corrupt_chunks: int
    messages_lost: int | None

    @property
    def complete(self) -> bool:
        """The source was whole: nothing was dropped."""
        return not self.cut_off and not self.corrupt_chunks and self.messages_lost == 0


def recover(source: str | Path, destination: str | Path) -> Recovered:
    """Rewrite a (possibly cut-off or damaged) recording into a valid, indexed file of every intact message.

    Raises:
        InputError: the source is not a readable MCAP file.
        OutputError: the destination exists or cannot be written.
    """
    recording = Recording(source)
    destination = Path(destination)
    if destination.exists():
        raise OutputError(destination, "it already exists")
    metadata = recording.metadata()
    try:
        out = open(destination, "xb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise OutputError(destination, exc.strerror or str(exc)) from exc
    try:
        with out:
            count = _copy(recording, metadata, Writer(out))
    except BaseException as exc:
        destination.unlink(missing_ok=True)  # half a copy repairs nothing: leave no file under the name
        if isinstance(exc, OSError):
            raise OutputError(destination, f"{exc.strerror or exc} (nothing written)") from exc
        raise
    return Recovered(count, recording.break_offset is not None or recording.truncated, len(recording.corrupt_chunks),
                     recording.messages_lost)


def _copy(recording: Recording, metadata: dict[str, dict[str, str]], writer: Writer) -> int:
    """Write `metadata` and every message the reader yields of `recording`; returns the messages written."""
    count = 0
    writer.start(profile="cfkit", library="cfkit recover")
    for name, values in metadata.items():
        writer.add_metadata(name, values)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    for message in recording.messages():
        channel, schema = message._channel, message._schema
        if channel.id not in channel_ids:
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            channel_ids[channel.id] = writer.register_channel(
                channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0), dict(channel.metadata))
        writer.add_message(channel_ids[channel.id], message.log_time_ns, message.data, message.publish_time_ns,
                           message.sequence)
        count += 1
    writer.finish()
    return count


@dataclass
class TopicInfo:
    """One topic of a recording."""

    topic: str
    schema: str
    count: int
    rate_hz: float


@dataclass
class RecordingInfo:
    """What `cfkit info` reports about a recording."""

    path: Path
    size_bytes: int
    clean: bool
    duration_s: float
    start_ns: int
    topics: list[TopicInfo]
    metadata: dict[str, dict[str, str]]
    frames: int
    dropped_frames: int
    late_frames: int
    message_count: int
    telemetry: dict[str, DroneTelemetry] = field(default_factory=dict)  # drone -> summary; empty: none recorded
    corrupt_chunks: int = 0
    messages_lost: int | None = 0


LATE_FRAME_NS = 100_000_000  # a frame arriving more than 100 ms after capture is late


def recording_info(path: str | Path) -> RecordingInfo:
    """Duration, topics with schema, count and rate, dropped and late camera frames, each drone's telemetry,
    metadata, cleanliness, corrupt chunks and the messages lost in them.

    Dropped frames are gaps in the camera's frame counter (the image messages' MCAP sequence); late frames
    arrived more than 100 ms after they were captured. Telemetry is every `cfkit.Telemetry` topic
    (`/<drone>/telemetry`), summed up by `cfkit.io.telemetry.summarize`.
    """
    from cfkit.io.recording import TOPIC_IMAGE

    recording = Recording(path)
    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    first = last = None
    frames = dropped = late = 0
    previous_sequence = None
    telemetry: dict[str, list] = {}
    for message in recording.messages():
        counts[message.topic] = counts.get(message.topic, 0) + 1
        schemas[message.topic] = message.schema_name
        first = message.log_time_ns if first is None else min(first, message.log_time_ns)
        last = message.log_time_ns if last is None else max(last, message.log_time_ns)
        if message.topic == TOPIC_IMAGE:
            frames += 1
            if previous_sequence is not None and message.sequence > previous_sequence + 1:
                dropped += message.sequence - previous_sequence - 1
            previous_sequence = message.sequence
            if message.log_time_ns - message.publish_time_ns > LATE_FRAME_NS:
                late += 1
        elif message.schema_name == TELEMETRY_SCHEMA:
            telemetry.setdefault(message.topic.strip("/").split("/")[0], []).append(message.decode())
    duration = (last - first) / 1e9 if first is not None else 0.0
    topics = [TopicInfo(t, schemas[t], n, n / duration if duration > 0 else float("nan"))
              for t, n in sorted(counts.items())]
    return RecordingInfo(recording.path, recording.size, recording.clean, duration, first or 0, topics,
                         recording.metadata(), frames, dropped, late, sum(counts.values()),
                         {drone: summarize(drone, samples) for drone, samples in sorted(telemetry.items())},
                         len(recording.corrupt_chunks), recording.messages_lost)
