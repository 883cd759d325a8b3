"""The tolerant MCAP reader every stage uses, plus `info` and `recover`.

A clean file (summary and footer present) is read through its index. A cut-off one (crash, power loss,
full disk) is read record by record up to the break; `Recording.truncated` says so and the reader logs a
warning naming the file. Messages come decoded, through the FileDescriptorSets the files carry, so
reading needs no generated code.

Over 400 lines: the indexed and the record-by-record reading paths share one decoder and one error policy.
"""

from __future__ import annotations

import io
import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from cfkit.errors import InputError, OutputError
from cfkit.io.telemetry import TELEMETRY_SCHEMA, DroneTelemetry, summarize

log = logging.getLogger(__name__)

_MAGIC = b"\x89MCAP0\r\n"
# What a damaged file makes the mcap readers raise (struct.error is not an McapError).
_READ_ERRORS = (McapError, struct.error, EOFError, ValueError, zstandard.ZstdError, RuntimeError)
# cfkit writes chunks of about 1 MiB; a record claiming more than this is the garbage of a cut-off file.
_RECORD_SIZE_LIMIT = 256 << 20


# MCAP record framing (opcode u8, length u64) and the hot records, parsed with struct instead of mcap's
# stream classes: the bulk of a recording is small pose messages, and this is several times faster.
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_METADATA = 0x02, 0x03, 0x04, 0x05, 0x06, 0x0C
_RECORD_TYPES = {_OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_METADATA: Metadata}


def _parse_record(opcode: int, payload: bytes) -> object:
    if opcode == _OP_MESSAGE:
        channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(payload)
        return Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                       data=payload[_MESSAGE_HEAD.size:])
    stream = ReadDataStream(io.BytesIO(payload))
    return _RECORD_TYPES[opcode].read(stream) if opcode != _OP_CHANNEL else Channel.read(stream)


def _chunk_records(payload: bytes, channel_ids: set[int] | None = None) -> Iterator[object]:
    """Schema, channel and message records inside one chunk record (messages only of `channel_ids`, if given)."""
    _, _, uncompressed_size, _, compression_length = _CHUNK_HEAD.unpack_from(payload)
    at = _CHUNK_HEAD.size
    compression = payload[at:at + compression_length].decode()
    at += compression_length
    (records_length,) = struct.unpack_from("<Q", payload, at)
    data = payload[at + 8:at + 8 + records_length]
    if compression == "zstd":
        data = zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
    elif compression == "lz4":
        data = lz4.frame.decompress(data)
    elif compression:
        raise McapError(f"unsupported chunk compression {compression!r}")
    view = memoryview(data)
    at, end = 0, len(data)
    while at < end:
        opcode, length = _RECORD_HEAD.unpack_from(view, at)
        at += _RECORD_HEAD.size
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

    def decode(self):
        """The protobuf message, built from the schema the file carries."""
        decoder = self._decoders.get(self._schema.id) if self._decoders is not None else None
        if decoder is None:
            decoder = DecoderFactory().decoder_for("protobuf", self._schema)
            if self._decoders is not None:
                self._decoders[self._schema.id] = decoder
        return decoder(self.data)


class Recording:
    """An opened MCAP recording.

    Args:
        path: the file.

    Raises:
        InputError: missing, empty, not an MCAP file, or broken before its first message.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, "no such file" if not self.path.exists() else "not a file")
        size = self.path.stat().st_size
        if size == 0:
            raise InputError(self.path, "empty file (not an MCAP recording)")
        with open(self.path, "rb") as f:
            head = f.read(len(_MAGIC))
        if head != _MAGIC[: len(head)] or len(head) < len(_MAGIC):
            raise InputError(self.path, "not an MCAP file (bad magic bytes)")
        self.size = size
        self.truncated = False
        self.summary = None
        try:
            with open(self.path, "rb") as f:
                self.summary = SeekingReader(f).get_summary()
        except _READ_ERRORS:
            self.summary = None
        if self.summary is None:
            self.truncated = True
        self._decoders: dict = {}
        self.messages_read = 0
        self.break_offset: int | None = None

    @property
    def clean(self) -> bool:
        """Closed properly: summary, indexes and footer present."""
        return not self.truncated

    def metadata(self) -> dict[str, dict[str, str]]:
        """All metadata records, name -> key/value strings."""
        if not self.truncated:
            with open(self.path, "rb") as f:
                return {m.name: dict(m.metadata) for m in SeekingReader(f).iter_metadata()}
        found: dict[str, dict[str, str]] = {}
        for record in self._scan():
            if isinstance(record, Metadata):
                found[record.name] = dict(record.metadata)
        return found

    def messages(self, topics: list[str] | str | None = None) -> Iterator[RecordedMessage]:
        """Messages in file order (which is log-time order for cfkit's own files), optionally of some topics.

        On a cut-off file this stops at the break, logs a warning and sets `break_offset`.
        """
        wanted = {topics} if isinstance(topics, str) else set(topics) if topics is not None else None
        if not self.truncated:
            yield from self._indexed(wanted)
            return
        yield from self._from_records(self._scan(), wanted)

    def _indexed(self, wanted: set[str] | None) -> Iterator[RecordedMessage]:
        summary = self.summary
        channels = summary.channels
        if not summary.chunk_indexes:  # an unchunked file: its records are all in the data section
            yield from self._from_records(self._scan(), wanted)
            return
        ids = None if wanted is None else {c.id for c in channels.values() if c.topic in wanted}
        with open(self.path, "rb") as f:
            for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                f.seek(index.chunk_start_offset)
                _, length = _RECORD_HEAD.unpack(f.read(_RECORD_HEAD.size))
                for record in _chunk_records(f.read(length), ids):
                    if not isinstance(record, Message):
                        continue
                    channel = channels.get(record.channel_id)
                    if channel is None or (wanted is not None and channel.topic not in wanted):
                        continue
                    schema = summary.schemas.get(channel.schema_id)
                    self.messages_read += 1
                    yield RecordedMessage(channel.topic, schema.name if schema else "", record.log_time,
                                          record.publish_time, record.sequence, record.data, schema, self._decoders)

    def _from_records(self, records: Iterator[object], wanted: set[str] | None) -> Iterator[RecordedMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for record in records:
            if isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or (wanted is not None and channel.topic not in wanted):
                    continue
                schema = schemas.get(channel.schema_id)
                self.messages_read += 1
                yield RecordedMessage(channel.topic, schema.name if schema else "", record.log_time,
                                      record.publish_time, record.sequence, record.data, schema, self._decoders)
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record

    def _scan(self) -> Iterator[object]:
        """Every schema, channel, metadata and message record up to the end or the first damaged record."""
        with open(self.path, "rb") as f:
            f.seek(len(_MAGIC))
            offset = len(_MAGIC)
            try:
                while True:
                    head = f.read(_RECORD_HEAD.size)
                    if len(head) < _RECORD_HEAD.size:
                        if head:
                            raise EOFError
                        break
                    opcode, length = _RECORD_HEAD.unpack(head)
                    if length > _RECORD_SIZE_LIMIT:
                        raise ValueError(f"record length {length}")
                    payload = f.read(length)
                    if len(payload) < length:
                        raise EOFError
                    if opcode == _OP_CHUNK:
                        yield from _chunk_records(payload)
                    elif opcode in _RECORD_TYPES:
                        yield _parse_record(opcode, payload)
                    elif opcode == _OP_FOOTER:
                        break
                    offset += _RECORD_HEAD.size + length
            except _READ_ERRORS:
                self.break_offset = offset
                log.warning("%s is cut off (no summary; damaged from about byte %d of %d): read the messages before "
                            "the break", self.path, self.break_offset, self.size)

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


def recover(source: str | Path, destination: str | Path) -> tuple[int, bool]:
    """Rewrite a (possibly cut-off) recording into a valid, indexed file.

    Returns:
        `(messages saved, whether the source was complete)`.

    Raises:
        InputError: the source is not a readable MCAP file.
        OutputError: the destination exists or cannot be written.
    """
    recording = Recording(source)
    destination = Path(destination)
    if destination.exists():
        raise OutputError(destination, "it already exists")
    try:
        out = open(destination, "xb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise OutputError(destination, exc.strerror or str(exc)) from exc
    count = 0
    with out:
        writer = Writer(out)
        header_written = False
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for record in _all_records(recording):
            if not header_written:
                writer.start(profile="cfkit", library="cfkit recover")
                header_written = True
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue
                if channel.id not in channel_ids:
                    schema = schemas.get(channel.schema_id)
                    if schema is not None and schema.id not in schema_ids:
                        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    channel_ids[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0),
                        dict(channel.metadata))
                writer.add_message(channel_ids[channel.id], record.log_time, record.data, record.publish_time,
                                   record.sequence)
                count += 1
        if not header_written:
            writer.start(profile="cfkit", library="cfkit recover")
        writer.finish()
    return count, recording.clean


def _all_records(recording: Recording) -> Iterator[object]:
    """Schema, channel, metadata and message records of a clean or cut-off file, in file order."""
    if recording.truncated:
        yield from recording._scan()
        return
    with open(recording.path, "rb") as f:
        reader = SeekingReader(f)
        yield from reader.iter_metadata()
        seen_schemas, seen_channels = set(), set()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in seen_schemas:
                seen_schemas.add(schema.id)
                yield schema
            if channel.id not in seen_channels:
                seen_channels.add(channel.id)
                yield channel
            yield message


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


LATE_FRAME_NS = 100_000_000  # a frame arriving more than 100 ms after capture is late


def recording_info(path: str | Path) -> RecordingInfo:
    """Duration, topics with schema, count and rate, dropped and late camera frames, each drone's telemetry,
    metadata, cleanliness.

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
                         {drone: summarize(drone, samples) for drone, samples in sorted(telemetry.items())})
