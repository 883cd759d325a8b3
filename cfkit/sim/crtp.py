"""CRTP wire basics the simulated Crazyflie speaks: headers, ports, type codes, compressed quaternions.

A CRTP packet is `[header][payload 0-30 bytes]`; the header is `port << 4 | reserved << 2 | channel`.
cflib sets the two reserved bits (`0x0C`), the firmware leaves them 0; both forms mean the same packet,
so parsing ignores them and the simulator answers the way the firmware does (reserved bits clear).
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum
from typing import NamedTuple

MAX_PAYLOAD = 30


class Port(IntEnum):
    """CRTP ports (firmware `crtp.h`, cflib `CRTPPort`)."""

    CONSOLE = 0
    PARAM = 2
    COMMANDER = 3
    MEM = 4
    LOGGING = 5
    LOCALIZATION = 6
    COMMANDER_GENERIC = 7
    SETPOINT_HL = 8
    SUPERVISOR = 9
    PLATFORM = 13
    LINKCTRL = 15


class Packet(NamedTuple):
    """One parsed CRTP packet."""

    port: int
    channel: int
    payload: bytes


def parse(raw: bytes) -> Packet | None:
    """Split a datagram into port, channel and payload; `None` for an empty one.

    Payloads longer than 30 bytes are kept (the caller decides): cflib's UDP driver does not validate sizes.
    """
    if not raw:
        return None
    header = raw[0]
    return Packet((header >> 4) & 0x0F, header & 0x03, bytes(raw[1:]))


def build(port: int, channel: int, payload: bytes = b"") -> bytes:
    """A packet as the firmware sends it (reserved bits clear), payload cut to 30 bytes."""
    return bytes([((port & 0x0F) << 4) | (channel & 0x03)]) + bytes(payload[:MAX_PAYLOAD])


def is_null(raw: bytes) -> bool:
    """A null packet (port 15, channel 3, e.g. `0xFF`): radio polls and the UDP scan probe; the firmware ignores it."""
    return bool(raw) and (raw[0] & 0xF3) == 0xF3


# Log variable type codes (firmware `log.h`): code -> (struct format, size).
LOG_TYPES: dict[int, str] = {1: "<B", 2: "<H", 3: "<I", 4: "<b", 5: "<h", 6: "<i", 7: "<f", 8: "<e"}
LOG_UINT8, LOG_UINT16, LOG_UINT32, LOG_INT8, LOG_INT16, LOG_INT32, LOG_FLOAT, LOG_FP16 = range(1, 9)

# Param type byte (firmware `param.h`): size in bits 0-1, float bit 2, unsigned bit 3.
PARAM_TYPES: dict[int, str] = {
    0x08: "<B", 0x09: "<H", 0x0A: "<I", 0x0B: "<Q",
    0x00: "<b", 0x01: "<h", 0x02: "<i", 0x03: "<q",
    0x05: "<e", 0x06: "<f", 0x07: "<d",
}  # fmt: skip
PARAM_UINT8, PARAM_UINT16, PARAM_UINT32 = 0x08, 0x09, 0x0A
PARAM_INT8, PARAM_INT16, PARAM_INT32 = 0x00, 0x01, 0x02
PARAM_FLOAT = 0x06
PARAM_EXTENDED = 0x10
PARAM_CORE = 0x20
PARAM_RONLY = 0x40

FP16_MAX = 65504.0
FLOAT32_MAX = 3.4028234663852886e38


def pack_value(fmt: str, value: float) -> bytes:
    """Pack `value` as the firmware would store it in a C variable of that type.

    Integers are truncated toward zero and saturated (a C cast of an out-of-range float is undefined; the
    simulator must not raise), half floats saturate at +-65504, floats overflow to infinity, NaN becomes 0
    for integer types.
    """
    code = fmt[-1]
    if code == "d":
        return struct.pack(fmt, float(value))
    if code == "f":
        v = float(value)
        if math.isfinite(v) and abs(v) > FLOAT32_MAX:
            v = math.copysign(math.inf, v)  # what a C double-to-float conversion gives
        return struct.pack(fmt, v)
    if code == "e":
        v = float(value)
        if math.isfinite(v):
            v = max(-FP16_MAX, min(FP16_MAX, v))
        return struct.pack(fmt, v)
    v = float(value)
    iv = 0 if not math.isfinite(v) else int(v)
    bits = struct.calcsize(fmt) * 8
    if code.isupper():
        lo, hi = 0, (1 << bits) - 1
    else:
        lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return struct.pack(fmt, max(lo, min(hi, iv)))


def decompress_quaternion(comp: int) -> tuple[float, float, float, float]:
    """Unpack the firmware's 32-bit compressed unit quaternion (`quatcompress.h`) to `(x, y, z, w)`.

    Bits 31-30 hold the index of the largest component; the other three follow in index order from bit 29
    down, 10 bits each: a sign bit relative to the (positive) largest, then a 9-bit magnitude scaled by
    `511 * sqrt(2)`. The largest component is recovered from the unit norm.
    """
    comp &= 0xFFFFFFFF
    largest = comp >> 30
    q = [0.0, 0.0, 0.0, 0.0]
    shift = 20
    squares = 0.0
    for i in range(4):
        if i == largest:
            continue
        field = (comp >> shift) & 0x3FF
        shift -= 10
        magnitude = (field & 0x1FF) / 511.0 / math.sqrt(2.0)
        q[i] = -magnitude if field & 0x200 else magnitude
        squares += q[i] * q[i]
    q[largest] = math.sqrt(max(0.0, 1.0 - squares))
    return q[0], q[1], q[2], q[3]
