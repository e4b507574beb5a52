"""The CRTP services of the simulated firmware: bytes in, bytes out.

One `CrtpServices` answers what cflib and the Crazyflie PC client ask of a real Crazyflie 2.1
(link source and echo, platform version and device type, log TOC v2 and blocks, param TOC v2 /
read / write and the misc channel: set by name, extended type, default value, persistent
store / state / clear; the memory subsystem; the RPYT commander, generic setpoints, the
high-level commander, the supervisor, the localization port's emergency stop, console text).
Decoding stops at the first thing that is wrong with a packet: it is counted under a reason in
`bad_packets`, logged at debug level, and answered only where the firmware answers too. Nothing
a client sends can raise out of `handle()`, and nothing sent back can make cflib raise: error
codes are limited to the errno values cflib's Log class knows.
"""
from __future__ import annotations

import collections
import logging
import math
import struct
import zlib
from dataclasses import dataclass
from typing import Callable

from crazy_safegil.sim import crtp
from crazy_safegil.sim.crtp import Port, VarType

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 12            # >= 9: current setpoint types; >= 11: v2 param misc; >= 12: supervisor port
LINK_SOURCE_ID = b"Bitcraze Crazyflie"
FIRMWARE_VERSION = b"crazy_safegil-sim"
DEVICE_TYPE_NAME = b"Crazyflie 2.1"

# param misc channel (3) commands
MISC_SETBYNAME, MISC_VALUE_UPDATED, MISC_GET_EXTENDED_TYPE, MISC_PERSISTENT_STORE, MISC_PERSISTENT_GET_STATE, \
    MISC_PERSISTENT_CLEAR, MISC_GET_DEFAULT_VALUE, MISC_GET_EXTENDED_TYPE_V2, MISC_GET_DEFAULT_VALUE_V2 = range(9)
PARAM_PERSISTENT_NOT_STORED, PARAM_PERSISTENT_STORED, PARAM_NOT_FOUND = 0, 1, 2
# supervisor port (9): channel 1 commands, channel 0 info request for the whole bit field
SUPERVISOR_ARM, SUPERVISOR_RECOVER, SUPERVISOR_EMERGENCY_STOP, SUPERVISOR_EMERGENCY_STOP_WATCHDOG = 1, 2, 3, 4
SUPERVISOR_GET_STATE_BITFIELD = 0x0C
# localization port (6) generic channel: the legacy emergency stop
LOCALIZATION_EMERGENCY_STOP, LOCALIZATION_EMERGENCY_STOP_WATCHDOG = 3, 4
MAX_LOG_BLOCKS = 16
MAX_LOG_VARS = 128
MAX_LOG_PAYLOAD = 26             # 30 bytes minus block id and 3-byte timestamp


@dataclass(frozen=True)
class LogVar:
    group: str
    name: str
    type: VarType
    read: Callable[[], float]


@dataclass(frozen=True)
class ParamVar:
    group: str
    name: str
    type: VarType
    read: Callable[[], float]
    write: Callable[[float], None] | None = None   # None: read-only
    default: float | None = None                   # the firmware's default (None: read-only, no default)
    persistent: bool = False                       # can be stored in the EEPROM

    def toc_type_byte(self) -> int:
        return self.type.param_code | (0 if self.write else crtp.PARAM_READ_ONLY) | \
            (crtp.PARAM_EXTENDED if self.persistent else 0)

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


def toc_crc(entries) -> int:
    """Cache key of a TOC: changes whenever any entry's type, group or name does."""
    blob = b"".join(bytes([e.type.log_code, e.type.param_code]) + f"{e.group}.{e.name};".encode()
                    for e in entries)
    return zlib.crc32(blob) & 0xFFFFFFFF


@dataclass
class _LogBlock:
    items: list            # (LogVar, fetch VarType)
    period_ms: int = 0
    next_ms: int = 0
    running: bool = False
    pack: Callable[[], bytes] = bytes

    @property
    def payload_size(self) -> int:
        return sum(fetch.size for _, fetch in self.items)


class CrtpServices:
    """The packet side of one simulated Crazyflie. Not thread-safe: the caller holds a lock."""

    def __init__(self, firmware_hooks: "FirmwareHooks", log_vars: list[LogVar], params: list[ParamVar],
                 memories: list | None = None):
        self.hooks = firmware_hooks
        self.set_tables(log_vars, params)
        self.memories = memories or []
        self.persistent: dict[str, bytes] = {}      # the EEPROM's parameter storage: survives reboots
        self.blocks: dict[int, _LogBlock] = {}
        self.bad_packets: collections.Counter[str] = collections.Counter()
        self.inert_packets: collections.Counter[str] = collections.Counter()
        self.packets_in = 0
        self.toc_item_requests = 0

    def set_tables(self, log_vars: list[LogVar], params: list[ParamVar]) -> None:
        """The log and parameter tables: at boot, and again when a controller stage is flashed
        (before a client connects: the TOC CRCs change)."""
        self.log_vars = log_vars
        self.params = params
        self.log_crc = toc_crc(log_vars)
        self.param_crc = toc_crc(params)
        self._param_by_name = {p.full_name: i for i, p in enumerate(params)}

    # ------------------------------------------------------------------ entry
    def handle(self, raw: bytes) -> list[bytes]:
        """Answer one raw CRTP packet; returns the raw replies (possibly none)."""
        self.packets_in += 1
        try:
            pk = crtp.decode(raw)
            if pk is None:
                return self._bad("empty or oversized")
            handler = self._handlers.get(pk.port)
            if handler is None:
                return self._bad(f"unknown port {pk.port}")
            return handler(self, pk)
        except Exception as exc:  # a bug here must not take the simulated drone down
            log.warning("simulator: packet %r raised %s", raw[:8], exc)
            return self._bad("internal error")

    def _bad(self, reason: str) -> list[bytes]:
        self.bad_packets[reason] += 1
        log.debug("simulator: ignored packet (%s)", reason)
        return []

    def reboot(self) -> None:
        """After the drone rebooted: stored persistent parameters take effect again."""
        for name, raw in self.persistent.items():
            p = self.params[self._param_by_name[name]]
            p.write(struct.unpack(p.type.fmt, raw)[0])

    # ------------------------------------------------------------------ link & platform
    def _link(self, pk: crtp.Packet) -> list[bytes]:
        if pk.channel == 0:
            # Echo. cflib's latency ping unpacks every echo as <Bd (9 bytes) and raises in its
            # receive thread on anything else, so unlike the firmware only that size is echoed.
            if len(pk.data) != 9:
                return self._bad("echo of a size cflib cannot parse")
            return [pk.encode()]
        if pk.channel == 1:      # link source: the first thing cflib asks
            return [crtp.Packet(Port.LINK, 1, LINK_SOURCE_ID.ljust(30, b"\0")).encode()]
        if pk.channel == 3 and not pk.data:    # null packet (also the UDP scan probe)
            return [bytes([0xFF])]
        return self._bad("unknown link channel")

    def _platform(self, pk: crtp.Packet) -> list[bytes]:
        cmd = pk.data[:1]
        if pk.channel == 1 and cmd == b"\x00":   # protocol version
            return [crtp.Packet(Port.PLATFORM, 1, b"\x00" + struct.pack("<i", PROTOCOL_VERSION)).encode()]
        if pk.channel == 1 and cmd == b"\x01":   # firmware version string
            return [crtp.Packet(Port.PLATFORM, 1, b"\x01" + FIRMWARE_VERSION + b"\0").encode()]
        if pk.channel == 1 and cmd == b"\x02":   # device type name
            return [crtp.Packet(Port.PLATFORM, 1, b"\x02" + DEVICE_TYPE_NAME + b"\0").encode()]
        if pk.channel == 0 and cmd == b"\x03":   # user notification (LEDs): answered, nothing to show
            return [crtp.Packet(Port.PLATFORM, 0, b"").encode()]
        if pk.channel == 0 and cmd in (b"\x01", b"\x02"):   # legacy arming / crash recovery
            if cmd == b"\x01":
                ok, state = self.hooks.arm(bool(pk.data[1])) if len(pk.data) >= 2 else (False, self.hooks.arm(None)[1])
            else:
                ok, state = self.hooks.recover()
            return [crtp.Packet(Port.PLATFORM, 0, cmd + bytes([int(ok), int(state)])).encode()]
        if pk.channel == 0 and cmd == b"\x00":   # radio continuous wave: no radio to test here
            self.inert_packets["continuous wave"] += 1
            return [pk.encode()]
        return self._bad("unsupported platform command")

    # ------------------------------------------------------------------ memories
    def _mem(self, pk: crtp.Packet) -> list[bytes]:
        d = pk.data
        if not d:
            return self._bad("empty memory packet")
        if pk.channel == 0:
            if d[0] == 1:                                  # number of memories
                return [crtp.Packet(Port.MEM, 0, bytes([1, len(self.memories)])).encode()]
            if d[0] == 2 and len(d) >= 2:                  # details of one memory
                if d[1] >= len(self.memories):
                    return self._bad("unknown memory id")
                m = self.memories[d[1]]
                body = bytes([2, d[1], m.type]) + struct.pack("<I", m.size) + m.serial[:8].ljust(8, b"\0")
                return [crtp.Packet(Port.MEM, 0, body).encode()]
            return self._bad("unsupported memory command")
        if pk.channel not in (1, 2) or len(d) < 5 + (pk.channel == 1):
            return self._bad("truncated memory request")
        mem_id, addr = d[0], struct.unpack_from("<I", d, 1)[0]
        head = d[:5]
        if mem_id >= len(self.memories):
            return self._bad("unknown memory id")
        m = self.memories[mem_id]
        if pk.channel == 1:                                # read <B id, I addr, B length>
            length = d[5]
            data = m.read(addr, length) if length <= crtp.MAX_PAYLOAD - 6 else None
            if data is None:
                return [crtp.Packet(Port.MEM, 1, head + bytes([crtp.EIO])).encode()]
            return [crtp.Packet(Port.MEM, 1, head + b"\0" + data).encode()]
        ok = m.write(addr, d[5:])                           # write <B id, I addr, data...>
        return [crtp.Packet(Port.MEM, 2, head + bytes([0 if ok else crtp.EIO])).encode()]

    # ------------------------------------------------------------------ TOCs
    def _toc(self, pk: crtp.Packet, entries, crc: int, type_byte, port: int, extra_info: bytes) -> list[bytes] | None:
        cmd = pk.data[0]
        if cmd == 3:                       # info v2
            return [crtp.Packet(port, 0, b"\x03" + struct.pack("<HI", len(entries), crc) + extra_info).encode()]
        if cmd == 2 and len(pk.data) >= 3:  # item v2
            self.toc_item_requests += 1
            ident = struct.unpack_from("<H", pk.data, 1)[0]
            if ident >= len(entries):
                return [crtp.Packet(port, 0, b"\x02").encode()]     # the firmware's "no such item"
            e = entries[ident]
            body = struct.pack("<H", ident) + bytes([type_byte(e)]) + e.group.encode() + b"\0" + e.name.encode() + b"\0"
            return [crtp.Packet(port, 0, b"\x02" + body).encode()]
        return None

    # ------------------------------------------------------------------ log
    def _log(self, pk: crtp.Packet) -> list[bytes]:
        if not pk.data:
            return self._bad("empty log packet")
        if pk.channel == 0:
            replies = self._toc(pk, self.log_vars, self.log_crc, lambda e: e.type.log_code, Port.LOG,
                                bytes([MAX_LOG_BLOCKS, MAX_LOG_VARS]))
            return replies if replies is not None else self._bad("unknown log TOC command")
        if pk.channel != 1:
            return self._bad("unknown log channel")
        cmd = pk.data[0]
        if cmd == 5:                                   # reset: delete every block
            self.blocks.clear()
            return [crtp.Packet(Port.LOG, 1, b"\x05\x00\x00").encode()]
        if len(pk.data) < 2:
            return self._bad("truncated log command")
        block_id = pk.data[1]

        def reply(errno: int) -> list[bytes]:
            return [crtp.Packet(Port.LOG, 1, bytes([cmd, block_id, errno])).encode()]

        if cmd in (6, 7):                              # create / append v2
            return reply(self._log_add(cmd, block_id, pk.data[2:]))
        block = self.blocks.get(block_id)
        if cmd == 3:                                   # start, period in 10 ms units
            if block is None or len(pk.data) < 3:
                return reply(crtp.ENOENT)
            block.period_ms = 10 * max(1, pk.data[2])
            block.next_ms = self.hooks.time_ms() + block.period_ms
            block.running = True
            return reply(0)
        if cmd == 4:                                   # stop
            if block is None:
                return reply(crtp.ENOENT)
            block.running = False
            return reply(0)
        if cmd == 2:                                   # delete
            if self.blocks.pop(block_id, None) is None:
                return reply(crtp.ENOENT)
            return reply(0)
        self._bad("unknown log command")
        return reply(crtp.ENOEXEC)

    def _log_add(self, cmd: int, block_id: int, spec: bytes) -> int:
        # Whole (type, id) triples only: cflib leaves a dangling type byte when an id no longer
        # fits and repeats that variable in the next append, and the firmware ignores the rest.
        items = []
        for i in range(0, len(spec) - len(spec) % 3, 3):
            type_byte, var_id = struct.unpack_from("<BH", spec, i)
            fetch = crtp.BY_LOG_CODE.get(type_byte & 0x0F)
            if var_id >= len(self.log_vars) or fetch is None:
                return crtp.ENOENT
            items.append((self.log_vars[var_id], fetch))
        block = self.blocks.get(block_id)
        if cmd == 6:
            if block is not None:
                return crtp.EEXIST
            if len(self.blocks) >= MAX_LOG_BLOCKS:
                return crtp.ENOMEM
            block = _LogBlock([])
        elif block is None:
            return crtp.ENOENT
        if sum(len(b.items) for b in self.blocks.values() if b is not block) + len(block.items) + len(items) \
                > MAX_LOG_VARS:
            return crtp.ENOMEM
        if block.payload_size + sum(f.size for _, f in items) > MAX_LOG_PAYLOAD:
            return crtp.E2BIG
        block.items.extend(items)
        block.pack = _packer(block.items)
        self.blocks[block_id] = block
        return 0

    def due_log_packets(self, now_ms: int) -> list[bytes]:
        """Log data packets of every running block whose period has elapsed at `now_ms`."""
        out = []
        for block_id, block in self.blocks.items():
            if not block.running or now_ms < block.next_ms:
                continue
            # Keep the grid: a late call sends once and skips the missed periods, like the firmware.
            missed = (now_ms - block.next_ms) // block.period_ms
            block.next_ms += (missed + 1) * block.period_ms
            ts = now_ms & 0xFFFFFF
            out.append(bytes([_LOG_DATA_HEADER, block_id, ts & 0xFF, (ts >> 8) & 0xFF, ts >> 16]) + block.pack())
        return out

    # ------------------------------------------------------------------ param
    def _param(self, pk: crtp.Packet) -> list[bytes]:
        if not pk.data:
            return self._bad("empty param packet")
        if pk.channel == 0:
            replies = self._toc(pk, self.params, self.param_crc, ParamVar.toc_type_byte, Port.PARAM, b"")
            return replies if replies is not None else self._bad("unknown param TOC command")
        if pk.channel == 3:
            return self._param_misc(pk)
        if len(pk.data) < 2:
            return self._bad("truncated param packet")
        ident = struct.unpack_from("<H", pk.data)[0]
        if ident >= len(self.params):
            # The firmware answers an unknown id with PARAM_NOT_FOUND / ENOENT after the id.
            self.bad_packets["unknown param id"] += 1
            return [crtp.Packet(Port.PARAM, pk.channel, pk.data[:2] + bytes([crtp.ENOENT])).encode()]
        p = self.params[ident]
        if pk.channel == 1:                        # read: <H id> 0 <value>
            return [crtp.Packet(Port.PARAM, 1, pk.data[:2] + b"\0" + p.type.pack(p.read())).encode()]
        value = pk.data[2:]
        if len(value) != p.type.size:
            return self._bad("param write of the wrong size")
        if p.write is None:
            return self._bad("write to a read-only param")     # the firmware does not answer either
        (v,) = struct.unpack(p.type.fmt, value)
        if math.isfinite(v):
            p.write(v)
        else:
            # Refused (no NaN reaches the simulation), but answered: cflib's parameter thread
            # waits for the echo, which carries the value the drone still holds.
            self.bad_packets["non-finite param value"] += 1
        return [crtp.Packet(Port.PARAM, 2, pk.data[:2] + p.type.pack(p.read())).encode()]

    def _param_misc(self, pk: crtp.Packet) -> list[bytes]:
        d = pk.data
        cmd = d[0]
        if cmd == MISC_SETBYNAME:
            return self._param_set_by_name(d)
        if cmd not in (MISC_GET_EXTENDED_TYPE, MISC_PERSISTENT_STORE, MISC_PERSISTENT_GET_STATE,
                       MISC_PERSISTENT_CLEAR, MISC_GET_DEFAULT_VALUE, MISC_GET_EXTENDED_TYPE_V2,
                       MISC_GET_DEFAULT_VALUE_V2):
            return self._bad("unknown param misc command")
        if len(d) < 3:
            return self._bad("truncated param misc command")
        head = d[:3]
        ident = struct.unpack_from("<H", d, 1)[0]
        p = self.params[ident] if ident < len(self.params) else None

        def reply(body: bytes) -> list[bytes]:
            return [crtp.Packet(Port.PARAM, 3, head + body).encode()]

        if cmd == MISC_GET_EXTENDED_TYPE:
            return reply(bytes([1 if p is not None and p.persistent else PARAM_NOT_FOUND]))
        if cmd == MISC_GET_EXTENDED_TYPE_V2:
            return reply(b"\x00\x01" if p is not None and p.persistent else bytes([crtp.ENOENT]))
        if cmd in (MISC_GET_DEFAULT_VALUE, MISC_GET_DEFAULT_VALUE_V2):
            if p is None or p.write is None or p.default is None:     # read-only: no default value
                return reply(bytes([PARAM_NOT_FOUND if cmd == MISC_GET_DEFAULT_VALUE else crtp.ENOENT]))
            value = p.type.pack(p.default)
            return reply(value if cmd == MISC_GET_DEFAULT_VALUE else b"\x00" + value)
        if p is None:
            return reply(bytes([crtp.ENOENT if cmd != MISC_PERSISTENT_GET_STATE else PARAM_NOT_FOUND]))
        if cmd == MISC_PERSISTENT_STORE:
            if not p.persistent:
                return reply(bytes([crtp.ENOENT]))
            self.persistent[p.full_name] = p.type.pack(p.read())
            return reply(b"\x00")
        if cmd == MISC_PERSISTENT_CLEAR:
            # The firmware's storage delete reports success whether or not a value was stored.
            self.persistent.pop(p.full_name, None)
            return reply(b"\x00")
        default = p.type.pack(p.default if p.default is not None else p.read())
        stored = self.persistent.get(p.full_name)
        if stored is None:
            return reply(bytes([PARAM_PERSISTENT_NOT_STORED]) + default)
        return reply(bytes([PARAM_PERSISTENT_STORED]) + default + stored)

    def _param_set_by_name(self, d: bytes) -> list[bytes]:
        parts = d[1:].split(b"\0", 2)
        if len(parts) < 3 or not parts[2]:
            return self._bad("malformed param set-by-name")
        group, name, rest = parts
        type_code, value = rest[0], rest[1:]
        prefix = d[:1 + len(group) + 1 + len(name) + 1]
        idx = self._param_by_name.get(f"{group.decode(errors='replace')}.{name.decode(errors='replace')}")
        if idx is None:
            err = crtp.ENOENT
        else:
            p = self.params[idx]
            if type_code != p.type.param_code:
                err = crtp.EINVAL
            elif p.write is None:
                err = crtp.EACCES
            elif len(value) < p.type.size:
                return self._bad("truncated param set-by-name")
            else:
                (v,) = struct.unpack_from(p.type.fmt, value)
                if not math.isfinite(v):
                    return self._bad("non-finite param value")
                p.write(v)
                err = 0
        return [crtp.Packet(Port.PARAM, 3, prefix + bytes([err])).encode()]

    # ------------------------------------------------------------------ commanders
    def _commander(self, pk: crtp.Packet) -> list[bytes]:
        if pk.channel != 0 or len(pk.data) != 14:
            return self._bad("malformed RPYT setpoint")
        roll, pitch, yawrate, thrust = struct.unpack("<fffH", pk.data)
        if not all(map(math.isfinite, (roll, pitch, yawrate))):
            return self._bad("non-finite setpoint")
        self.hooks.rpyt(roll, pitch, yawrate, thrust)
        return []

    def _generic(self, pk: crtp.Packet) -> list[bytes]:
        if not pk.data:
            return self._bad("empty generic setpoint")
        kind = pk.data[0]
        if pk.channel == 1:                            # meta commands
            if kind == 0 and len(pk.data) == 5:
                self.hooks.notify_stop(struct.unpack_from("<I", pk.data, 1)[0])
                return []
            return self._bad("malformed meta command")
        if pk.channel != 0:
            return self._bad("unknown generic setpoint channel")
        if kind == 0 and len(pk.data) == 1:
            self.hooks.stop()
            return []
        reason = self.hooks.generic_setpoint(kind, pk.data[1:])
        return self._bad(reason) if reason else []

    def _high_level(self, pk: crtp.Packet) -> list[bytes]:
        if pk.channel != 0 or not pk.data:
            return self._bad("malformed high-level command")
        result = self.hooks.high_level(pk.data[0], pk.data[1:])
        if isinstance(result, str):
            return self._bad(result)
        # The firmware answers every command: the packet's first 3 bytes, then the result.
        return [crtp.Packet(Port.HIGH_LEVEL, 0, pk.data[:3].ljust(3, b"\0") + bytes([result & 0xFF])).encode()]

    def _supervisor(self, pk: crtp.Packet) -> list[bytes]:
        if not pk.data:
            return self._bad("empty supervisor packet")
        cmd = pk.data[0]
        if pk.channel == 0:                            # info
            bits = self.hooks.supervisor_bitfield()
            if cmd == SUPERVISOR_GET_STATE_BITFIELD:
                return [crtp.Packet(Port.SUPERVISOR, 0, bytes([0x80 | cmd]) + struct.pack("<H", bits)).encode()]
            if 1 <= cmd <= 11:                        # one bit each, CMD_CAN_BE_ARMED .. CMD_HL_CONTROL_DISABLED
                # cflib reads every port-9 response 0x81 / 0x82 as an arming / recovery answer
                # (3 bytes) whatever its channel: those two get a padding byte so that it cannot raise.
                body = bytes([0x80 | cmd, (bits >> (cmd - 1)) & 1]) + (b"\0" if cmd in (1, 2) else b"")
                return [crtp.Packet(Port.SUPERVISOR, 0, body).encode()]
            return self._bad("unknown supervisor info request")
        if pk.channel != 1:
            return self._bad("unknown supervisor channel")
        if cmd == SUPERVISOR_EMERGENCY_STOP:
            self.hooks.emergency_stop()
            return []
        if cmd == SUPERVISOR_EMERGENCY_STOP_WATCHDOG:
            self.hooks.emergency_stop_watchdog()
            return []
        if cmd == SUPERVISOR_ARM:
            if len(pk.data) < 2:
                return self._bad("truncated arming request")
            ok, armed = self.hooks.arm(bool(pk.data[1]))
        elif cmd == SUPERVISOR_RECOVER:
            ok, armed = self.hooks.recover()
        else:
            return self._bad("unknown supervisor command")
        return [crtp.Packet(Port.SUPERVISOR, 1, bytes([0x80 | cmd, int(ok), int(armed)])).encode()]

    def _localization(self, pk: crtp.Packet) -> list[bytes]:
        if not pk.data and pk.channel != 0:
            return self._bad("empty localization packet")
        if pk.channel == 1:                            # generic channel
            if pk.data[0] == LOCALIZATION_EMERGENCY_STOP:
                self.hooks.emergency_stop()
                return []
            if pk.data[0] == LOCALIZATION_EMERGENCY_STOP_WATCHDOG:
                self.hooks.emergency_stop_watchdog()
                return []
        if pk.channel in (0, 1):
            # External position / pose: the simulated Flow-deck estimate does not fuse it.
            self.inert_packets["external position or pose"] += 1
            return []
        return self._bad("unknown localization channel")

    def _console(self, pk: crtp.Packet) -> list[bytes]:
        return self._bad("console input")

    _handlers = {
        Port.LINK: _link, Port.PLATFORM: _platform, Port.MEM: _mem, Port.LOG: _log,
        Port.PARAM: _param, Port.COMMANDER: _commander, Port.GENERIC_SETPOINT: _generic,
        Port.HIGH_LEVEL: _high_level, Port.SUPERVISOR: _supervisor, Port.LOCALIZATION: _localization,
        Port.CONSOLE: _console,
    }

    def console_packets(self, text: str) -> list[bytes]:
        raw = text.encode()
        return [crtp.Packet(Port.CONSOLE, 0, raw[i:i + crtp.MAX_PAYLOAD]).encode()
                for i in range(0, len(raw), crtp.MAX_PAYLOAD)]


_LOG_DATA_HEADER = crtp.header(Port.LOG, 2)


def _packer(items) -> Callable[[], bytes]:
    """One struct.pack for a whole log block (the per-sample hot path); a non-finite value is sent
    as 0, an integer saturates to its type."""
    st = struct.Struct("<" + "".join(fetch.fmt[1:] for _, fetch in items))
    reads = [(var.read, _CONVERT[fetch.fmt]) for var, fetch in items]

    def pack() -> bytes:
        return st.pack(*[conv(read()) for read, conv in reads])
    return pack


def _float_converter(top: float):
    def conv(v) -> float:
        if -top <= v <= top:        # NaN fails both comparisons
            return v
        return 0.0 if v != v else math.copysign(top, float(v))
    return conv


def _int_converter(lo: int, hi: int):
    def conv(v) -> int:
        try:
            i = int(v)
        except (OverflowError, ValueError):      # inf, nan
            return 0
        return lo if i < lo else hi if i > hi else i
    return conv


_CONVERT = {t.fmt: (_float_converter(3.4028234e38 if t.fmt == "<f" else 65504.0) if t.fmt in ("<f", "<e")
                    else _int_converter(*crtp.INT_RANGE[t.fmt])) for t in crtp.TYPES}


class FirmwareHooks:
    """What the services call on the flight side (implemented by the simulated drone)."""

    def time_ms(self) -> int: ...
    def rpyt(self, roll_deg, wire_pitch_deg, wire_yawrate_deg_s, thrust) -> None: ...
    def generic_setpoint(self, kind: int, payload: bytes) -> str | None: ...
    def stop(self) -> None: ...
    def notify_stop(self, remain_valid_ms: int) -> None: ...
    def high_level(self, cmd: int, payload: bytes) -> int | str: ...
    def supervisor_bitfield(self) -> int: ...
    def arm(self, do_arm: bool | None) -> tuple[bool, bool]: ...
    def recover(self) -> tuple[bool, bool]: ...
    def emergency_stop(self) -> None: ...
    def emergency_stop_watchdog(self) -> None: ...
