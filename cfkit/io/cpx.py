"""CPX (Crazyflie Packet eXchange) as the AI-deck speaks it over TCP, and the WiFi image streamer's format.

Pure Python, no sockets: the camera adapter (`cfkit.io.camera`) and the simulated AI-deck
(`cfkit.sim.aideck_server`) both build on it.

Wire format (see `docs/camera-and-mocap.md`):
- TCP framing: `u16 length (little-endian) | CPX routing header (2 B) | data`; `length` counts the routing
  header and the data, at most 1022 (so at most 1020 data bytes).
- Routing header: byte 0 = `dst | src << 3 | lp << 6` (bit 7 reserved, 0); byte 1 = `function | version << 6`
  (version 0).
- Image streamer (function APP): one header packet whose 11 data bytes are `<BHHBBI` = magic 0xBC, width,
  height, depth (bytes per pixel), type (0 raw, 1 JPEG), size; then `size` bytes of image data in packets of
  1020 bytes, the last one shorter. The GAP8 library sets LP = 1 on every packet, so LP delimits nothing:
  frames are reassembled from the size in the header.

`ImageStreamParser` reassembles frames from the byte stream. It never trusts the stream: any length,
reserved bit or version that cannot be CPX, and any chunk that does not fit the frame being assembled, drops
that frame and makes the parser hunt for the next image header packet (a regular-expression search, so
garbage costs no per-byte Python loop). A frame is only yielded when every one of its bytes arrived in the
streamer's own chunking (raw) or between a JPEG start and end marker (JPEG).

Over 400 lines: the framing, the routing header and the image streamer are one wire format, tested as one.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

CPX_MTU = 1022  # routing header + data, the ESP32 and GAP8 limit
CPX_HEADER_SIZE = 2
MAX_DATA_SIZE = CPX_MTU - CPX_HEADER_SIZE  # 1020: the image streamer's chunk size
IMAGE_MAGIC = 0xBC
IMAGE_HEADER = struct.Struct("<BHHBBI")  # magic, width, height, depth, type, size
IMAGE_HEADER_SIZE = IMAGE_HEADER.size  # 11
# Defaults that bound what a header can make the receiver allocate (the HM01B0 gives at most 324x324x1).
MAX_SIDE = 4096
MAX_IMAGE_BYTES = 16 * 1024 * 1024
JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"


class Target(IntEnum):
    """CPX destinations and sources."""

    STM32 = 1
    ESP32 = 2
    HOST = 3
    GAP8 = 4


class Function(IntEnum):
    """CPX functions."""

    SYSTEM = 1
    CONSOLE = 2
    CRTP = 3
    WIFI_CTRL = 4
    APP = 5
    TEST = 0x0E
    BOOTLOADER = 0x0F


class ImageType(IntEnum):
    """The image streamer's `type` field."""

    RAW = 0
    JPEG = 1


class CpxDecodeError(ValueError):
    """Bytes that are not a valid CPX packet or image header."""


@dataclass(frozen=True)
class CpxHeader:
    """A CPX routing header.

    Attributes:
        destination: 0-7 (`Target`).
        source: 0-7 (`Target`).
        function: 0-63 (`Function`).
        last_packet: the LP flag (the GAP8 library sets it on every packet; it delimits nothing).
        version: 0-3; 0 is the only defined version.
    """

    destination: int
    source: int
    function: int
    last_packet: bool = True
    version: int = 0

    def __post_init__(self) -> None:
        for name, value, top in (("destination", self.destination, 7), ("source", self.source, 7),
                                 ("function", self.function, 63), ("version", self.version, 3)):
            if not 0 <= value <= top:
                raise ValueError(f"CPX {name} must be 0-{top}, got {value}")

    def encode(self) -> bytes:
        """The 2 header bytes."""
        return bytes((self.destination | self.source << 3 | int(self.last_packet) << 6,
                      self.function | self.version << 6))

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview) -> CpxHeader:
        """Parse 2 header bytes.

        Raises:
            CpxDecodeError: not 2 bytes, or the reserved bit is set.
        """
        if len(data) != CPX_HEADER_SIZE:
            raise CpxDecodeError(f"a CPX header is 2 bytes, got {len(data)}")
        b0, b1 = data[0], data[1]
        if b0 & 0x80:
            raise CpxDecodeError(f"CPX header byte 0x{b0:02x} has the reserved bit set")
        return cls(b0 & 7, (b0 >> 3) & 7, b1 & 0x3F, bool(b0 & 0x40), b1 >> 6)


# What the wifi-img-streamer's GAP8 sends: GAP8 -> HOST, APP, LP = 1 (bytes 0x63 0x05).
STREAMER_ROUTE = CpxHeader(Target.HOST, Target.GAP8, Function.APP, last_packet=True)


@dataclass(frozen=True)
class CpxPacket:
    """A routing header and its data (at most 1020 bytes)."""

    header: CpxHeader
    data: bytes


def encode_packet(header: CpxHeader, data: bytes | bytearray | memoryview) -> bytes:
    """One packet as framed on the TCP stream: `u16 length | header | data`.

    Raises:
        ValueError: more than 1020 data bytes.
    """
    if len(data) > MAX_DATA_SIZE:
        raise ValueError(f"CPX data is at most {MAX_DATA_SIZE} bytes, got {len(data)}")
    return struct.pack("<H", CPX_HEADER_SIZE + len(data)) + header.encode() + bytes(data)


def decode_packets(stream: bytes | bytearray | memoryview) -> tuple[list[CpxPacket], bytes]:
    """Split a TCP byte stream into packets (no resynchronisation; for tools and tests).

    Returns:
        The complete packets, and the trailing bytes of an incomplete one.

    Raises:
        CpxDecodeError: a length outside 2-1022 or an invalid header.
    """
    stream = bytes(stream)
    packets, pos = [], 0
    while len(stream) - pos >= 2:
        (length,) = struct.unpack_from("<H", stream, pos)
        if not CPX_HEADER_SIZE <= length <= CPX_MTU:
            raise CpxDecodeError(f"CPX length {length} at offset {pos} is outside 2-{CPX_MTU}")
        if len(stream) - pos < 2 + length:
            break
        header = CpxHeader.decode(stream[pos + 2 : pos + 4])
        packets.append(CpxPacket(header, stream[pos + 4 : pos + 2 + length]))
        pos += 2 + length
    return packets, stream[pos:]


@dataclass(frozen=True)
class ImageHeader:
    """The image streamer's header packet.

    Attributes:
        width: pixels.
        height: pixels.
        depth: bytes per pixel (1 on the AI-deck).
        image_type: `ImageType.RAW` or `ImageType.JPEG`.
        size: bytes of image data that follow (width * height * depth for raw).
    """

    width: int
    height: int
    depth: int
    image_type: int
    size: int

    def encode(self) -> bytes:
        """The 11 data bytes of the header packet."""
        return IMAGE_HEADER.pack(IMAGE_MAGIC, self.width, self.height, self.depth, self.image_type, self.size)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview) -> ImageHeader:
        """Parse the 11 data bytes of a header packet (fields are not range-checked: see `problem`).

        Raises:
            CpxDecodeError: not 11 bytes or a wrong magic.
        """
        if len(data) != IMAGE_HEADER_SIZE:
            raise CpxDecodeError(f"an image header is {IMAGE_HEADER_SIZE} bytes, got {len(data)}")
        magic, width, height, depth, image_type, size = IMAGE_HEADER.unpack(data)
        if magic != IMAGE_MAGIC:
            raise CpxDecodeError(f"image header magic is 0x{magic:02x}, not 0x{IMAGE_MAGIC:02x}")
        return cls(width, height, depth, image_type, size)

    def problem(self, max_side: int = MAX_SIDE, max_bytes: int = MAX_IMAGE_BYTES) -> str | None:
        """Why this header cannot describe a real frame, or None when it can."""
        if not (1 <= self.width <= max_side and 1 <= self.height <= max_side):
            return f"image size {self.width}x{self.height} is outside 1-{max_side}"
        if not 1 <= self.depth <= 4:
            return f"depth {self.depth} is outside 1-4"
        if self.image_type == ImageType.RAW:
            if self.size != self.width * self.height * self.depth:
                return f"raw size {self.size} is not {self.width}x{self.height}x{self.depth}"
        elif self.image_type == ImageType.JPEG:
            if self.size < len(JPEG_SOI) + len(JPEG_EOI):
                return f"JPEG size {self.size} is too small"
        else:
            return f"image type {self.image_type} is neither raw (0) nor JPEG (1)"
        if self.size > max_bytes:
            return f"image of {self.size} bytes is over the {max_bytes}-byte cap"
        return None


def image_packets(
    header: ImageHeader, data: bytes | bytearray | memoryview, route: CpxHeader = STREAMER_ROUTE
) -> list[bytes]:
    """The TCP frames the wifi-img-streamer sends for one image: the header packet, then the data.

    Raw data goes in 1020-byte chunks, the last one shorter. JPEG data goes as the GAP8 sends it: one packet
    with the file header (up to the end of the start-of-scan segment), the entropy-coded body in 1020-byte
    chunks, one packet with the end marker. No zero-length packet is ever emitted (the ESP32 drops them).

    Args:
        header: the image header; `size` must equal `len(data)`.
        data: the image bytes (raw, row-major, or a JPEG file).
        route: the routing header of every packet.

    Raises:
        ValueError: `size` does not match the data.
    """
    data = memoryview(bytes(data))
    if header.size != len(data):
        raise ValueError(f"header size {header.size} != {len(data)} data bytes")
    pieces: list[memoryview] = []
    if header.image_type == ImageType.JPEG:
        split = _jpeg_header_end(data)
        parts = [data[:split], data[split:-2], data[-2:]] if split else [data]
    else:
        parts = [data]
    for part in parts:
        pieces.extend(part[i : i + MAX_DATA_SIZE] for i in range(0, len(part), MAX_DATA_SIZE))
    prefix = route.encode()
    out = [struct.pack("<H", CPX_HEADER_SIZE + IMAGE_HEADER_SIZE) + prefix + header.encode()]
    out.extend(struct.pack("<H", CPX_HEADER_SIZE + len(p)) + prefix + p for p in pieces if len(p))
    return out


def _jpeg_header_end(data: memoryview) -> int:
    """Offset just past the start-of-scan segment of a JPEG file, or 0 if it has none before its end marker."""
    raw = bytes(data)
    sos = raw.find(b"\xff\xda")
    if sos < 0 or sos + 4 > len(raw) - 2 or raw[-2:] != JPEG_EOI:
        return 0
    end = sos + 2 + struct.unpack_from(">H", raw, sos + 2)[0]
    return end if end <= len(raw) - 2 else 0


@dataclass(frozen=True)
class ImageMessage:
    """One reassembled image, still encoded.

    Attributes:
        header: its image header.
        data: exactly `header.size` bytes.
        header_time_ns: the `time_ns` passed with the bytes that completed its header packet.
        complete_time_ns: the `time_ns` passed with the bytes that completed the image.
    """

    header: ImageHeader
    data: bytearray
    header_time_ns: int
    complete_time_ns: int


@dataclass
class ParserStats:
    """What the parser saw (counters since creation).

    Attributes:
        frames: images yielded.
        incomplete: images whose header arrived but whose data did not fit or never all came, plus runs of
            image data whose header was never seen.
        resyncs: times the stream could not be CPX and the parser hunted for the next image header.
        garbage_bytes: bytes skipped while hunting.
        bad_headers: APP packets that looked like image headers but described no possible image.
        other_packets: well-formed packets of other functions or destinations (ignored).
    """

    frames: int = 0
    incomplete: int = 0
    resyncs: int = 0
    garbage_bytes: int = 0
    bad_headers: int = 0
    other_packets: int = 0


# An image header packet: length 13, a routing byte with bit 7 clear and destination HOST, APP version 0, magic.
_HEADER_SIGNATURE = re.compile(
    b"\\x0d\\x00[" + b"".join(b"\\x%02x" % b for b in range(0x80) if b & 7 == Target.HOST) + b"]\\x05\\xbc"
)
_APP = int(Function.APP)  # plain ints in the per-packet loop
_HOST = int(Target.HOST)
_SIGNATURE_LEN = 5


class ImageStreamParser:
    """Reassembles image-streamer frames from a CPX-over-TCP byte stream, of any image size.

    Feed it with `feed(data, time_ns)`, or without copies: `recv_into(parser.recv_buffer())` then
    `parser.commit(n, time_ns)`. Both return the images completed by these bytes. Call `reset()` when the
    connection drops (a new connection starts on a packet boundary).

    Args:
        max_side: largest width or height accepted, pixels.
        max_image_bytes: largest image size accepted, bytes.
        capacity: receive buffer size, bytes (one `recv` at most this much).
    """

    def __init__(self, max_side: int = MAX_SIDE, max_image_bytes: int = MAX_IMAGE_BYTES, capacity: int = 1 << 19):
        if capacity < 2 * (CPX_MTU + 2):
            raise ValueError(f"capacity must be at least {2 * (CPX_MTU + 2)} bytes")
        self.max_side = max_side
        self.max_image_bytes = max_image_bytes
        self.stats = ParserStats()
        self._buf = bytearray(capacity)
        self._view = memoryview(self._buf)
        self._end = 0  # valid bytes are _buf[0:_end]; parsing always restarts at 0 (compacted after each pass)
        self._hunting = False
        self._orphan = False  # inside a run of image data whose header was not seen
        self._frame: bytearray | None = None
        self._frame_header: ImageHeader | None = None
        self._frame_view: memoryview | None = None
        self._filled = 0
        self._header_time_ns = 0

    @property
    def in_frame(self) -> bool:
        """An image is half assembled."""
        return self._frame is not None

    def recv_buffer(self) -> memoryview:
        """The free part of the receive buffer, to `recv_into`; then call `commit`."""
        return self._view[self._end :]

    def commit(self, n: int, time_ns: int = 0) -> list[ImageMessage]:
        """Parse `n` bytes just written into `recv_buffer()`, received at host time `time_ns`."""
        if not 0 <= n <= len(self._buf) - self._end:
            raise ValueError(f"commit of {n} bytes does not fit the receive buffer")
        self._end += n
        return self._parse(time_ns)

    def feed(self, data: bytes | bytearray | memoryview, time_ns: int = 0) -> list[ImageMessage]:
        """Parse `data` (any length), received at host time `time_ns`."""
        data = memoryview(data).cast("B")
        out: list[ImageMessage] = []
        while len(data):
            free = self.recv_buffer()
            n = min(len(free), len(data))
            free[:n] = data[:n]
            data = data[n:]
            out.extend(self.commit(n, time_ns))
        return out

    def reset(self) -> None:
        """Forget the stream (the connection dropped); a half-assembled image counts as incomplete."""
        if self._frame is not None:
            self.stats.incomplete += 1
        self._drop_frame()
        self._end = 0
        self._hunting = False
        self._orphan = False

    def _drop_frame(self) -> None:
        self._frame = self._frame_header = self._frame_view = None
        self._filled = 0

    def _lose_sync(self) -> None:
        if self._frame is not None:
            self.stats.incomplete += 1
            self._drop_frame()
        self._hunting = True
        self._orphan = False
        self.stats.resyncs += 1

    def _parse(self, time_ns: int) -> list[ImageMessage]:
        out: list[ImageMessage] = []
        buf, view = self._buf, self._view
        pos, end = 0, self._end
        stats = self.stats
        while True:
            if self._hunting:
                match = _HEADER_SIGNATURE.search(buf, pos, end)
                if match is None:
                    keep = max(pos, end - (_SIGNATURE_LEN - 1))  # a signature may straddle two reads
                    stats.garbage_bytes += keep - pos
                    pos = keep
                    break
                stats.garbage_bytes += match.start() - pos
                pos = match.start()
                self._hunting = False
            if end - pos < 4:
                break
            length = buf[pos] | buf[pos + 1] << 8
            b0 = buf[pos + 2]
            b1 = buf[pos + 3]
            # Zero-data packets are never forwarded by the ESP32, so length 2 is as impossible as > 1022.
            if length <= CPX_HEADER_SIZE or length > CPX_MTU or b0 & 0x80 or b1 & 0xC0:
                self._lose_sync()
                pos += 1
                continue
            nxt = pos + 2 + length
            if nxt > end:
                break
            if b1 != _APP or b0 & 7 != _HOST:
                stats.other_packets += 1
                pos = nxt
                continue
            n = length - CPX_HEADER_SIZE
            start = pos + 4
            frame = self._frame
            if frame is not None:
                filled = self._filled
                size = len(frame)
                fits = filled + n == size or (
                    filled + n < size and (n == MAX_DATA_SIZE or self._frame_header.image_type == ImageType.JPEG)
                )
                if fits:
                    self._frame_view[filled : filled + n] = view[start:nxt]
                    filled += n
                    self._filled = filled
                    pos = nxt
                    if filled == size:
                        header = self._frame_header
                        self._drop_frame()
                        if header.image_type == ImageType.JPEG and (
                            frame[:2] != JPEG_SOI or frame[-2:] != JPEG_EOI
                        ):
                            stats.incomplete += 1
                        else:
                            stats.frames += 1
                            out.append(ImageMessage(header, frame, self._header_time_ns, time_ns))
                    continue
                # Does not fit: the frame is lost. A header packet starts the next one; anything else means
                # the stream is not what it claims to be.
                stats.incomplete += 1
                self._drop_frame()
                if not (n == IMAGE_HEADER_SIZE and buf[start] == IMAGE_MAGIC):
                    self._lose_sync()
                    pos += 1
                    continue
            if n == IMAGE_HEADER_SIZE and buf[start] == IMAGE_MAGIC:
                header = ImageHeader.decode(view[start:nxt])
                if header.problem(self.max_side, self.max_image_bytes) is None:
                    self._frame = bytearray(header.size)
                    self._frame_view = memoryview(self._frame)
                    self._frame_header = header
                    self._filled = 0
                    self._header_time_ns = time_ns
                    self._orphan = False
                else:
                    stats.bad_headers += 1
            elif not self._orphan:
                # Image data without its header (e.g. a stream joined mid-frame): one frame's worth lost.
                self._orphan = True
                stats.incomplete += 1
            pos = nxt
        # Compact: what is left is less than one packet (or a possible signature prefix).
        rest = end - pos
        if rest and pos:
            buf[:rest] = buf[pos:end]
        self._end = rest
        return out


def decode_image(message: ImageMessage) -> np.ndarray | None:
    """The image as a uint8 array: `(height, width)` for depth 1, else `(height, width, depth)`.

    Raw data is reshaped without a copy. JPEG data is decoded with OpenCV (grayscale for depth 1); a JPEG that
    does not decode to the header's size gives None.
    """
    h = message.header
    if h.image_type == ImageType.RAW:
        image = np.frombuffer(message.data, dtype=np.uint8)
        return image.reshape((h.height, h.width) if h.depth == 1 else (h.height, h.width, h.depth))
    import cv2  # imported here: parsing raw streams needs no OpenCV

    flags = cv2.IMREAD_GRAYSCALE if h.depth == 1 else cv2.IMREAD_COLOR
    image = cv2.imdecode(np.frombuffer(message.data, dtype=np.uint8), flags)
    if image is None or image.shape[:2] != (h.height, h.width):
        return None
    return image
