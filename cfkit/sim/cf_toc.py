"""Tables of contents of the simulated Crazyflie: its log variables and parameters, and their CRCs.

cflib caches a TOC under its CRC alone and never checks it, so the CRC must change whenever a TOC changes
and the log and parameter CRCs must differ. Like the firmware (`log.c`, `param_logic.c`) the CRC chains
standard CRC-32 over the entries: `crc_i = CRC32(le32(crc_{i-1}) | type | group NUL name NUL)`.

Both ports' channel 0 read a TOC with the same two v2 commands (`Toc.reply`): GET_INFO_V2 (count and CRC, plus
the log's block limits) and GET_ITEM_V2 (one entry). The v1 commands were removed from current firmware.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

from cfkit.sim.crtp import LOG_TYPES, PARAM_CORE, PARAM_EXTENDED, PARAM_RONLY, PARAM_TYPES

# A TOC item reply is `[cmd][id u16][type][group NUL][name NUL]` in 30 bytes.
MAX_NAME_CHARS = 24
CMD_GET_ITEM_V2, CMD_GET_INFO_V2 = 2, 3


@dataclass(frozen=True)
class LogVar:
    """A log variable: its TOC entry and how to read its current value.

    Attributes:
        group: TOC group, e.g. `stateEstimate`.
        name: name within the group, e.g. `x`.
        type_code: log storage type (1 uint8 ... 7 float, 8 FP16).
        read: returns the current value (called under the world lock).
    """

    group: str
    name: str
    type_code: int
    read: Callable[[], float]

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def toc_type(self) -> int:
        return self.type_code


@dataclass(frozen=True)
class ParamVar:
    """A parameter: TOC entry, default value, access and what writing it does.

    Attributes:
        group: TOC group.
        name: name within the group.
        type_code: param type code (0x08 uint8 ... 0x06 float).
        default: value at boot.
        readonly: the firmware refuses writes (no reply).
        persistent: stored in EEPROM; carries the EXTENDED bit, extended type 1.
        core: the firmware's CORE flag (stable API).
        on_write: called with the new value after a write (under the world lock).
    """

    group: str
    name: str
    type_code: int
    default: float
    readonly: bool = False
    persistent: bool = False
    core: bool = False
    on_write: Callable[[float], None] | None = None

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def fmt(self) -> str:
        return PARAM_TYPES[self.type_code]

    @property
    def toc_type(self) -> int:
        flags = (PARAM_EXTENDED if self.persistent else 0) | (PARAM_CORE if self.core else 0)
        return self.type_code | flags | (PARAM_RONLY if self.readonly else 0)


T = TypeVar("T", LogVar, ParamVar)


class Toc(Generic[T]):
    """An ordered table of contents; ids are indices."""

    def __init__(self, entries: Sequence[T]):
        names = [e.full_name for e in entries]
        if len(set(names)) != len(names):
            raise ValueError("duplicate TOC names")
        for e in entries:
            if len(e.group) + len(e.name) > MAX_NAME_CHARS:
                raise ValueError(f"{e.full_name}: group and name longer than {MAX_NAME_CHARS} characters")
            valid = LOG_TYPES if isinstance(e, LogVar) else PARAM_TYPES
            if e.type_code not in valid:
                raise ValueError(f"{e.full_name}: bad type code {e.type_code:#x}")
        self.entries: list[T] = list(entries)
        self._ids = {name: i for i, name in enumerate(names)}
        crc = 0
        for e in self.entries:
            crc = zlib.crc32(struct.pack("<IB", crc, e.toc_type) + self._naming(e))
        self.crc = crc
        self.item_requests = 0  # entries fetched by clients (a client with a TOC cache fetches none)

    @staticmethod
    def _naming(entry: LogVar | ParamVar) -> bytes:
        return entry.group.encode("ascii") + b"\0" + entry.name.encode("ascii") + b"\0"

    def __len__(self) -> int:
        return len(self.entries)

    def id_of(self, full_name: str) -> int:
        return self._ids[full_name]

    def get(self, ident: int) -> T | None:
        return self.entries[ident] if 0 <= ident < len(self.entries) else None

    def reply(self, data: bytes, info_extra: bytes = b"") -> bytes | None:
        """The answer to a TOC request (channel 0 of the log and parameter ports), None for no answer.

        Args:
            data: the request, `[cmd]...`.
            info_extra: appended to GET_INFO_V2's answer (the log port's max blocks and operations).

        Raises:
            IndexError, struct.error: the request is too short (the caller drops it).
        """
        cmd = data[0]
        if cmd == CMD_GET_INFO_V2:
            return struct.pack("<BHI", CMD_GET_INFO_V2, len(self), self.crc) + info_extra
        if cmd == CMD_GET_ITEM_V2:
            self.item_requests += 1
            ident = struct.unpack_from("<H", data, 1)[0]
            if self.get(ident) is None:
                return bytes([CMD_GET_ITEM_V2])
            return struct.pack("<BH", CMD_GET_ITEM_V2, ident) + self.item(ident)
        return None

    def item(self, ident: int) -> bytes:
        """`[type][group NUL][name NUL]` of entry `ident` (the caller adds cmd and id)."""
        e = self.entries[ident]
        return bytes([e.toc_type]) + self._naming(e)
