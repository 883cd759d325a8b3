"""The parameter service of the simulated Crazyflie (port 2), as `param_logic.c` answers it.

2:0 reads the TOC (`Toc.reply`); 2:1 reads `[id u16]` -> `[id][status][value]`; 2:2 writes are echoed (the
echo is how cflib learns the value; a read-only parameter gets no reply at all); 2:3 carries set-by-name,
extended types, default values and the persistent (EEPROM) store, in their V2 forms (protocol >= 11) and the
legacy ones.
"""

from __future__ import annotations

import errno
import struct

from cfkit.sim.cf_toc import ParamVar, Toc
from cfkit.sim.crtp import PARAM_TYPES, pack_value

MISC_SETBYNAME, MISC_VALUE_UPDATED, MISC_GET_EXTENDED_TYPE, MISC_PERSISTENT_STORE = 0, 1, 2, 3
MISC_PERSISTENT_GET_STATE, MISC_PERSISTENT_CLEAR, MISC_GET_DEFAULT_VALUE = 4, 5, 6
MISC_GET_EXTENDED_TYPE_V2, MISC_GET_DEFAULT_VALUE_V2 = 7, 8
EXTENDED_PERSISTENT = 1


class ParamStore:
    """Parameter values, their EEPROM copies, and the protocol that reads and writes them.

    Args:
        toc: the parameter table; `ParamVar.on_write` runs after each accepted write.
    """

    def __init__(self, toc: Toc[ParamVar]):
        self.toc = toc
        self.eeprom: dict[int, float] = {}  # survives `boot()`, like the real EEPROM survives a power cycle
        self.values: dict[int, float] = {}
        self.boot()

    def boot(self, overrides: dict[str, float] | None = None) -> None:
        """Values at power-on: the EEPROM copy of a persistent parameter, else its default, else `overrides`."""
        self.values = {i: self.eeprom.get(i, p.default) for i, p in enumerate(self.toc.entries)}
        for name, value in (overrides or {}).items():
            self.values[self.toc.id_of(name)] = value

    def __getitem__(self, full_name: str) -> float:
        return self.values[self.toc.id_of(full_name)]

    def set_quietly(self, full_name: str, value: float) -> None:
        """The firmware changing its own parameter (no callback, no message to the client, as the firmware does)."""
        self.values[self.toc.id_of(full_name)] = value

    def write(self, ident: int, value: float) -> None:
        self.values[ident] = value
        p = self.toc.entries[ident]
        if p.on_write is not None:
            p.on_write(value)

    def handle(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        """One request on channel 0 (TOC), 1 (read), 2 (write) or 3 (misc); returns `(channel, payload)` replies.

        Raises:
            IndexError, struct.error: the request is too short (the caller drops it).
        """
        if channel == 0:
            return [(0, reply)] if (reply := self.toc.reply(data)) is not None else []
        if channel == 1:
            ident = struct.unpack_from("<H", data)[0]
            p = self.toc.get(ident)
            if p is None:
                return [(1, struct.pack("<HB", ident, errno.ENOENT))]
            return [(1, struct.pack("<HB", ident, 0) + pack_value(p.fmt, self.values[ident]))]
        if channel == 2:
            ident = struct.unpack_from("<H", data)[0]
            p = self.toc.get(ident)
            if p is None:
                return [(2, struct.pack("<HB", ident, errno.ENOENT))]
            if p.readonly:
                return []
            self.write(ident, struct.unpack_from(p.fmt, data, 2)[0])
            return [(2, data)]
        if channel == 3:
            return [(3, reply)] if (reply := self._misc(data)) is not None else []
        return []

    def _misc(self, data: bytes) -> bytes | None:
        cmd = data[0]
        if cmd == MISC_SETBYNAME:
            parts = data[1:].split(b"\0", 2)
            if len(parts) < 3:
                raise IndexError("set-by-name without a NUL-terminated group and name")
            group, name, rest = parts
            err = self._set_by_name(group.decode("ascii", "replace"), name.decode("ascii", "replace"), rest)
            return bytes([cmd]) + group + b"\0" + name + b"\0" + bytes([err])
        ident = struct.unpack_from("<H", data, 1)[0]
        p = self.toc.get(ident)
        head = data[:3]
        not_found = head + bytes([errno.ENOENT])
        if cmd == MISC_GET_EXTENDED_TYPE:
            return head + bytes([EXTENDED_PERSISTENT if p is not None and p.persistent else 0])
        if cmd == MISC_GET_EXTENDED_TYPE_V2:
            return not_found if p is None else head + bytes([0, EXTENDED_PERSISTENT if p.persistent else 0])
        if cmd in (MISC_GET_DEFAULT_VALUE, MISC_GET_DEFAULT_VALUE_V2):
            if p is None or p.readonly:
                return not_found
            value = pack_value(p.fmt, p.default)
            return head + (bytes([0]) + value if cmd == MISC_GET_DEFAULT_VALUE_V2 else value)
        if cmd not in (MISC_PERSISTENT_STORE, MISC_PERSISTENT_CLEAR, MISC_PERSISTENT_GET_STATE):
            return None
        if p is None or not p.persistent:
            return not_found
        if cmd == MISC_PERSISTENT_STORE:
            self.eeprom[ident] = self.values[ident]
            return head + bytes([0])
        if cmd == MISC_PERSISTENT_CLEAR:
            self.eeprom.pop(ident, None)
            return head + bytes([0])
        default = pack_value(p.fmt, p.default)
        if ident in self.eeprom:
            return head + bytes([1]) + default + pack_value(p.fmt, self.eeprom[ident])
        return head + bytes([0]) + default

    def _set_by_name(self, group: str, name: str, rest: bytes) -> int:
        try:
            ident = self.toc.id_of(f"{group}.{name}")
        except KeyError:
            return errno.ENOENT
        p = self.toc.entries[ident]
        if p.readonly:
            return errno.EACCES
        if not rest or rest[0] & 0x0F != p.type_code or rest[0] & 0x0F not in PARAM_TYPES:
            return errno.EINVAL
        self.write(ident, struct.unpack_from(p.fmt, rest, 1)[0])
        return 0
