"""The per-frame result the GAP8 sends to the STM32: the Python twin of `firmware_app/common/cfk_msg.c`.

16 bytes, little-endian, the same over CPX (one APP packet, GAP8 -> STM32) and over the raw UART link:

| offset | type | field |
|---|---|---|
| 0 | u8 | magic 0xCF |
| 1 | u8 | version 1 |
| 2 | u32 | frame id |
| 6 | u16 | u, 1/16 px |
| 8 | u16 | v, 1/16 px |
| 10 | u16 | LED-on probability, 1/65535 |
| 12 | u16 | confidence, 1/65535 |
| 14 | u16 | CRC-16/CCITT-FALSE of bytes 0..13 |
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

MAGIC = 0xCF
VERSION = 1
SIZE = 16
_BODY = struct.Struct("<BBIHHHH")


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF, no reflection)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@dataclass(frozen=True)
class ResultMessage:
    """One frame's result.

    Attributes:
        frame_id: the GAP8's frame counter.
        u_q4: image column of the target, 1/16 px.
        v_q4: image row, 1/16 px.
        led_q16: LED-on probability, 1/65535.
        confidence_q16: confidence, 1/65535.
    """

    frame_id: int
    u_q4: int
    v_q4: int
    led_q16: int
    confidence_q16: int

    @property
    def u_px(self) -> float:
        return self.u_q4 / 16.0

    @property
    def v_px(self) -> float:
        return self.v_q4 / 16.0

    @property
    def led_probability(self) -> float:
        return self.led_q16 / 65535.0

    @property
    def confidence(self) -> float:
        return self.confidence_q16 / 65535.0


def encode(msg: ResultMessage) -> bytes:
    """The 16 wire bytes of a message."""
    body = _BODY.pack(MAGIC, VERSION, msg.frame_id, msg.u_q4, msg.v_q4, msg.led_q16, msg.confidence_q16)
    return body + struct.pack("<H", crc16(body))


def decode(data: bytes) -> ResultMessage | None:
    """The message in 16 bytes, or None if magic, version or CRC are wrong."""
    if len(data) != SIZE:
        return None
    magic, version, frame_id, u, v, led, conf = _BODY.unpack_from(data)
    if magic != MAGIC or version != VERSION or struct.unpack_from("<H", data, 14)[0] != crc16(data[:14]):
        return None
    return ResultMessage(frame_id, u, v, led, conf)


def _header_ok(buf: bytes | bytearray) -> bool:
    return (len(buf) < 1 or buf[0] == MAGIC) and (len(buf) < 2 or buf[1] == VERSION)


class StreamParser:
    """Messages from a byte stream with garbage and corruption (the UART link); the same algorithm as
    `cfk_msg_parser_feed`, so the counters agree byte for byte."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.messages = 0
        self.bad_crc = 0
        self.skipped_bytes = 0

    def _resync(self) -> None:
        start = 1
        while start < len(self.buffer) and not _header_ok(self.buffer[start:]):
            start += 1
        self.skipped_bytes += start
        del self.buffer[:start]

    def feed(self, data: bytes) -> list[ResultMessage]:
        """Consume bytes; returns the messages they completed."""
        found = []
        for byte in data:
            self.buffer.append(byte)
            while self.buffer and not _header_ok(self.buffer):
                self._resync()
            if len(self.buffer) < SIZE:
                continue
            msg = decode(bytes(self.buffer))
            if msg is not None:
                self.buffer.clear()
                self.messages += 1
                found.append(msg)
            else:
                self.bad_crc += 1
                self._resync()
        return found
