"""Log blocks of the simulated Crazyflie (port 5), as the firmware's `log.c` runs them.

5:0 reads the TOC (`Toc.reply`). Control requests on 5:1 are answered `[cmd][blockId][err]`; started blocks
stream `[blockId][u24 ms since boot][values]` on 5:2 at their period. Only the TOC v2 commands of current
firmware exist: the v1 create and append (0, 1) get ENOEXEC, as they do on a real Crazyflie.
"""

from __future__ import annotations

import errno
import struct
from dataclasses import dataclass, field

from cfkit.sim.cf_toc import LogVar, Toc
from cfkit.sim.crtp import LOG_TYPES, pack_value

CMD_DELETE = 2
CMD_START = 3
CMD_STOP = 4
CMD_RESET = 5
CMD_CREATE_V2 = 6
CMD_APPEND_V2 = 7
CMD_START_V2 = 8

MAX_BLOCKS = 16
MAX_OPS = 128
MAX_BLOCK_BYTES = 26
MEMORY_VARIABLE = 0xFFFF


@dataclass
class _Block:
    ident: int
    entries: list[tuple[LogVar, str]] = field(default_factory=list)
    period_s: float | None = None  # None: stopped
    single_shot: bool = False
    next_s: float = 0.0

    @property
    def size(self) -> int:
        return sum(struct.calcsize(fmt) for _, fmt in self.entries)


class LogBlocks:
    """The firmware's log block table.

    Args:
        toc: the log TOC the block entries refer to.
    """

    def __init__(self, toc: Toc[LogVar]):
        self._toc = toc
        self._blocks: dict[int, _Block] = {}

    @property
    def active(self) -> int:
        """Number of started blocks."""
        return sum(1 for b in self._blocks.values() if b.period_s is not None)

    def reset(self) -> None:
        self._blocks.clear()

    def handle(self, channel: int, data: bytes, now_s: float) -> list[tuple[int, bytes]]:
        """One request on channel 0 (TOC) or 1 (block control); returns `(channel, payload)` replies.

        Raises:
            IndexError, struct.error: the request is too short (the caller drops it).
        """
        if channel == 0:
            reply = self._toc.reply(data, info_extra=bytes([MAX_BLOCKS, MAX_OPS]))
            return [(0, reply)] if reply is not None else []
        if channel == 1:
            return [(1, self.control(data, now_s))]
        return []

    def control(self, payload: bytes, now_s: float) -> bytes:
        """Handle one 5:1 request; returns the reply payload `[cmd][blockId][err]`."""
        cmd = payload[0]
        if cmd == CMD_RESET:
            self.reset()
            return bytes([CMD_RESET, 0, 0])
        if len(payload) < 2:
            return bytes([cmd, 0, errno.ENOENT])
        ident = payload[1]
        handlers = {
            CMD_CREATE_V2: self._create,
            CMD_APPEND_V2: self._append,
            CMD_DELETE: self._delete,
            CMD_START: self._start,
            CMD_START_V2: self._start_v2,
            CMD_STOP: self._stop,
        }
        handler = handlers.get(cmd)
        err = errno.ENOEXEC if handler is None else handler(ident, payload[2:], now_s)
        return bytes([cmd, ident, err])

    def _entries(self, data: bytes) -> list[tuple[LogVar, str]] | None:
        entries = []
        i = 0
        while i < len(data):
            if i + 3 > len(data):
                return None
            fetch = data[i] & 0x0F
            var_id = data[i + 1] | data[i + 2] << 8
            # Raw memory variables (id 0xFFFF + address) read the firmware's RAM: nothing to read here.
            var = None if var_id == MEMORY_VARIABLE else self._toc.get(var_id)
            if var is None or fetch not in LOG_TYPES:
                return None
            entries.append((var, LOG_TYPES[fetch]))
            i += 3
        return entries

    def _add(self, block: _Block, data: bytes) -> int:
        entries = self._entries(data)
        if entries is None:
            return errno.ENOENT
        ops = sum(len(b.entries) for b in self._blocks.values())
        if ops + len(entries) > MAX_OPS:
            return errno.ENOMEM
        if block.size + sum(struct.calcsize(fmt) for _, fmt in entries) > MAX_BLOCK_BYTES:
            return errno.E2BIG
        block.entries.extend(entries)
        return 0

    def _create(self, ident: int, data: bytes, now_s: float) -> int:
        if ident in self._blocks:
            return errno.EEXIST
        if len(self._blocks) >= MAX_BLOCKS:
            return errno.ENOMEM
        block = _Block(ident)
        err = self._add(block, data)
        if err == 0:
            self._blocks[ident] = block
        return err

    def _append(self, ident: int, data: bytes, now_s: float) -> int:
        block = self._blocks.get(ident)
        return errno.ENOENT if block is None else self._add(block, data)

    def _delete(self, ident: int, data: bytes, now_s: float) -> int:
        return 0 if self._blocks.pop(ident, None) is not None else errno.ENOENT

    def _run(self, ident: int, period_ms: int, now_s: float) -> int:
        block = self._blocks.get(ident)
        if block is None:
            return errno.ENOENT
        block.single_shot = period_ms == 0
        block.period_s = max(period_ms, 10) / 1000.0
        block.next_s = now_s if block.single_shot else now_s + block.period_s
        return 0

    def _start(self, ident: int, data: bytes, now_s: float) -> int:
        return self._run(ident, (data[0] if data else 0) * 10, now_s)

    def _start_v2(self, ident: int, data: bytes, now_s: float) -> int:
        return self._run(ident, data[0] | data[1] << 8 if len(data) >= 2 else 0, now_s)

    def _stop(self, ident: int, data: bytes, now_s: float) -> int:
        block = self._blocks.get(ident)
        if block is None:
            return errno.ENOENT
        block.period_s = None
        return 0

    def due(self, now_s: float, boot_s: float) -> list[bytes]:
        """5:2 payloads of the blocks whose period has come, stamped with ms since boot (u24, wraps)."""
        out = []
        stamp = int(max(0.0, now_s - boot_s) * 1000) & 0xFFFFFF
        for block in self._blocks.values():
            if block.period_s is None or now_s + 1e-9 < block.next_s:
                continue
            values = b"".join(pack_value(fmt, var.read()) for var, fmt in block.entries)
            out.append(bytes([block.ident]) + stamp.to_bytes(3, "little") + values)
            if block.single_shot:
                block.period_s = None
                continue
            block.next_s += block.period_s
            if block.next_s <= now_s:  # fell behind (a slow step): no burst of stale packets
                block.next_s = now_s + block.period_s
        return out
