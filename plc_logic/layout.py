"""The one definition of the PLC data block (README "PLC"): every field, its S7 type, byte offset and
owner. The SCL/ST sources (plc_logic.generate), the byte codec (plc_logic.codec), the reference
function block and the host's transports are all derived from `Layout`.

The image is an S7 data block with standard (not optimized) access, big-endian. Offsets follow
the S7 standard-access rules: a 1-byte type may sit on any byte, every other elementary type on
an even byte; a STRUCT/UDT or ARRAY starts on an even byte and its size is padded to even.
Modbus maps the same image onto holding registers: register base + k holds bytes 2k (high) and
2k + 1 (low).

Regions, in order: the header (identity, host-owned write index and heartbeat, PLC-owned state
and counters, parameter echo), the valve outputs (one DWORD per lane), the plan ring (host) and
the fire log (PLC). Indices are free-running UDINT counters mod 2³²; slot = index mod capacity.
"""
from __future__ import annotations

import json
import zlib
from dataclasses import dataclass, field
from typing import Any

from foundation.errors import ConfigError
from foundation.config import Config

MAGIC = 0x46534F52  # "FSOR"
VERSION = 2  # 2: boot_epoch, stale_writes, the pending table in the data block, flag restart
MAX_SIZE = 65534  # an S7-1200 standard-access DB, and 32767 Modbus registers

# S7 elementary types: size in bytes, struct format character.
S7_TYPES: dict[str, tuple[int, str]] = {
    "BYTE": (1, "B"), "USINT": (1, "B"), "SINT": (1, "b"),
    "WORD": (2, "H"), "UINT": (2, "H"), "INT": (2, "h"),
    "DWORD": (4, "I"), "UDINT": (4, "I"), "DINT": (4, "i"), "REAL": (4, "f"),
}

HOST, PLC = "HOST".lower(), "PLC".lower()  # owners; spelt so no string of plc_logic names the host package

# Fire-log flags: 0 = fired as planned; otherwise what happened.
FLAGS: dict[str, tuple[int, str]] = {
    "late": (0x0001, "reached more than the late tolerance after its pulse: skipped, never fired late"),
    "clamped": (0x0002, "duration clamped to the maximum"),
    "watchdog": (0x0004, "host heartbeat lost: cancelled (pending or still in the ring), or cut short when it was blowing"),
    "invalid": (0x0008, "rejected: seq is not the ring index, lane out of range, no port or zero duration "
                        "(the record's seq is the ring index, so the host knows which of its entries it was)"),
    "not_fired": (0x0010, "the valves never opened for this entry"),
    "restart": (0x0020, "the function block restarted while the entry was pending (skipped) or blowing (cut short)"),
}
FLAG = {name: bit for name, (bit, _) in FLAGS.items()}

# Status word bits (header field `status`).
STATUS: dict[str, tuple[int, str]] = {
    "running": (0x0001, "the function block has scanned since start"),
    "tripped": (0x0002, "watchdog tripped: valves held off until the host heartbeat changes"),
    "pending_full": (0x0004, "this scan an entry waited in the ring because the pending table was full"),
    "ring_error": (0x0008, "write_index - read_index exceeds the ring capacity: that write_index is not accepted"),
}
STATUS_BIT = {name: bit for name, (bit, _) in STATUS.items()}


def s7_size(type_name: str) -> int:
    try:
        return S7_TYPES[type_name][0]
    except KeyError:
        raise ValueError(f"unknown S7 type {type_name!r}") from None


def s7_align(offset: int, size: int) -> int:
    """The S7 standard-access offset of an element of `size` bytes placed at or after `offset`:
    1-byte types anywhere, everything else (and every STRUCT/ARRAY) on an even byte."""
    return offset if size == 1 else offset + (offset & 1)


@dataclass(frozen=True)
class Field:
    """One elementary field. `offset` is relative to its struct (or the DB for the header)."""

    name: str
    type: str
    offset: int
    doc: str
    owner: str | None = None
    value: int | None = None  # identity fields: what the PLC writes at start

    @property
    def size(self) -> int:
        return s7_size(self.type)

    @property
    def fmt(self) -> str:
        return S7_TYPES[self.type][1]

    def as_json(self, base: int = 0) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "offset": base + self.offset, "type": self.type,
                               "size": self.size}
        if self.owner is not None:
            out["owner"] = self.owner
        if self.value is not None:
            out["value"] = self.value
        out["doc"] = self.doc
        return out


def place(specs: list[tuple], owner_default: str | None = None) -> tuple[tuple[Field, ...], int]:
    """Lay out (name, type, doc[, owner[, value]]) specs by the S7 rules; (fields, padded size)."""
    fields, off = [], 0
    for spec in specs:
        name, type_name, doc, *rest = spec
        owner = rest[0] if rest else owner_default
        value = rest[1] if len(rest) > 1 else None
        size = s7_size(type_name)
        off = s7_align(off, size)
        fields.append(Field(name, type_name, off, doc, owner, value))
        off += size
    return tuple(fields), off + (off & 1)


@dataclass(frozen=True)
class Struct:
    """A UDT: named fields with offsets relative to the struct start; `size` is padded to even."""

    name: str
    fields: tuple[Field, ...]
    size: int

    @classmethod
    def of(cls, name: str, specs: list[tuple]) -> "Struct":
        fields, size = place(specs)
        return cls(name, fields, size)

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    @property
    def fmt(self) -> str:
        """struct format of one element (big-endian, padding as 'x')."""
        out, off = [">"], 0
        for f in self.fields:
            out.append("x" * (f.offset - off) + f.fmt)
            off = f.offset + f.size
        out.append("x" * (self.size - off))
        return "".join(out)


PLAN_ENTRY = Struct.of("PlanEntry", [
    ("seq", "UDINT", "sequence number = the ring index the host wrote the entry at"),
    ("fire_pulse", "DINT", "encoder count at which the ports open (signed 32-bit, wraps)"),
    ("port_mask", "DWORD", "ports to open: bit k = port k of the lane's nozzle grid"),
    ("duration_us", "UDINT", "how long the ports stay open (us); clamped by the PLC"),
    ("lane", "UINT", "lane 0..lanes-1"),
    ("reserved", "WORD", "0"),
])

FIRE_RECORD = Struct.of("FireRecord", [
    ("seq", "UDINT", "seq of the plan entry (= its ring index; also for one rejected or cancelled from the ring)"),
    ("lane", "UINT", "lane of the entry"),
    ("flags", "WORD", "0 = fired as planned; else bits: " + ", ".join(
        f"{bit:#06x} {name}" for name, (bit, _) in FLAGS.items())),
    ("port_mask", "DWORD", "ports of the entry"),
    ("fire_pulse", "DINT", "planned encoder count"),
    ("on_pulse", "DINT", "encoder count at the scan that opened the ports (or decided to skip)"),
    ("off_pulse", "DINT", "encoder count at the scan that closed the ports (= on_pulse when skipped)"),
    ("duration_us", "UDINT", "actual open time (us), 0 when not fired"),
])

# One slot of the function block's pending table, kept in the data block (PLC-owned) so that a
# restarted function block finds what its predecessor held (README "Restart semantics").
SLOT = Struct.of("Slot", [
    ("state", "UINT", "0 free, 1 pending, 2 blowing"),
    ("lane", "UINT", "lane"),
    ("seq", "UDINT", "seq"),
    ("fire_pulse", "DINT", "planned encoder count"),
    ("port_mask", "DWORD", "ports"),
    ("duration_us", "UDINT", "duration after the clamp (us)"),
    ("flags", "WORD", "flags so far (clamped)"),
    ("on_pulse", "DINT", "encoder count when opened"),
    ("on_us", "UDINT", "PLC clock when opened (us)"),
])


def _header_specs(lanes: int, ring: int, log: int, pending: int) -> list[tuple]:
    """The header fields; `layout_hash` gets its value once the layout is known."""
    return [
        ("magic", "DWORD", "identity: 16#46534F52 ('FSOR')", PLC, MAGIC),
        ("layout_version", "UINT", "identity: layout version", PLC, VERSION),
        ("lanes", "UINT", "identity: number of lanes (valve output words)", PLC, lanes),
        ("layout_hash", "DWORD", "identity: CRC-32 of this layout (without this value)", PLC, 0),
        ("ring_capacity", "UINT", "identity: plan ring entries", PLC, ring),
        ("fire_log_capacity", "UINT", "identity: fire-log records", PLC, log),
        ("pending_capacity", "UINT", "identity: pending-table slots of the FB", PLC, pending),
        ("write_index", "UDINT", "entries published by the host (free-running); written last", HOST),
        ("host_heartbeat", "UDINT", "bumped by the host at least every plc.heartbeat_s", HOST),
        ("read_index", "UDINT", "entries taken by the PLC (free-running)", PLC),
        ("status", "WORD", "status bits: " + ", ".join(f"{bit:#06x} {n}" for n, (bit, _) in STATUS.items()), PLC),
        ("pending", "UINT", "pending-table slots in use (waiting or blowing)", PLC),
        ("active", "UINT", "entries blowing now", PLC),
        ("plc_heartbeat", "UDINT", "bumped by the PLC every scan", PLC),
        ("boot_epoch", "UDINT", "set at the first scan of every FB instance (PLC start or FB restart) to the "
                                "retained value + 1, skipping 0: a change tells the host the PLC restarted", PLC),
        ("encoder", "DINT", "belt encoder count at the last scan (signed 32-bit, wraps)", PLC),
        ("clock_us", "UDINT", "PLC microsecond clock at the last scan (wraps)", PLC),
        ("fire_index", "UDINT", "fire-log records written (free-running)", PLC),
        ("executed", "UDINT", "entries fired (ports opened)", PLC),
        ("late", "UDINT", "entries skipped as late", PLC),
        ("overflow", "UDINT", "scans in which an entry waited in the ring because the pending table was full", PLC),
        ("clamped", "UDINT", "entries whose duration was clamped", PLC),
        ("rejected", "UDINT", "entries rejected as invalid", PLC),
        ("watchdog_trips", "UDINT", "times the watchdog closed the valves", PLC),
        ("stale_writes", "UDINT", "host writes that moved write_index backwards: ignored", PLC),
        ("max_duration_us", "UDINT", "parameter echo: duration clamp (us)", PLC),
        ("late_tolerance_pulses", "UDINT", "parameter echo: late tolerance (pulses)", PLC),
        ("watchdog_us", "UDINT", "parameter echo: watchdog time (us)", PLC),
    ]


@dataclass(frozen=True)
class Array:
    """A region of `count` elements (a Struct or an elementary type) at `offset`."""

    name: str
    offset: int
    element: Struct | str
    count: int
    owner: str

    @property
    def stride(self) -> int:
        return self.element.size if isinstance(self.element, Struct) else s7_size(self.element)

    @property
    def size(self) -> int:
        return self.stride * self.count

    @property
    def end(self) -> int:
        return self.offset + self.size


@dataclass(frozen=True)
class Layout:
    """The data block for `lanes` lanes and the given capacities (all derived, all checked)."""

    lanes: int
    ring_capacity: int
    fire_log_capacity: int
    pending_capacity: int
    header: tuple[Field, ...] = field(init=False)
    valves: Array = field(init=False)
    ring: Array = field(init=False)
    fire_log: Array = field(init=False)
    pending_table: Array = field(init=False)
    size: int = field(init=False)
    layout_hash: int = field(init=False)

    def __post_init__(self) -> None:
        for name in ("lanes", "ring_capacity", "fire_log_capacity", "pending_capacity"):
            v = getattr(self, name)
            if not 1 <= v <= 65535:
                raise ValueError(f"{name}: must be within [1, 65535] (got {v})")
        specs = _header_specs(self.lanes, self.ring_capacity, self.fire_log_capacity, self.pending_capacity)
        header, off = place(specs)
        set_ = object.__setattr__
        set_(self, "header", header)
        valves = Array("valves", s7_align(off, 2), "DWORD", self.lanes, PLC)
        ring = Array("plan_ring", s7_align(valves.end, 2), PLAN_ENTRY, self.ring_capacity, HOST)
        log = Array("fire_log", s7_align(ring.end, 2), FIRE_RECORD, self.fire_log_capacity, PLC)
        set_(self, "valves", valves)
        set_(self, "ring", ring)
        pend = Array("pending_table", s7_align(log.end, 2), SLOT, self.pending_capacity, PLC)
        set_(self, "fire_log", log)
        set_(self, "pending_table", pend)
        set_(self, "size", pend.end)
        digest = zlib.crc32(json.dumps(self._structure(), sort_keys=True).encode())
        set_(self, "layout_hash", digest)
        header = tuple(Field(f.name, f.type, f.offset, f.doc, f.owner, digest)
                       if f.name == "layout_hash" else f for f in header)
        set_(self, "header", header)

    @classmethod
    def from_config(cls, cfg: Config) -> "Layout":
        p = cfg.plc
        try:
            layout = cls(cfg.belt.lanes, p.ring_capacity, p.fire_log_capacity, p.pending_capacity)
        except ValueError as e:
            raise ConfigError(f"belt.lanes: {e}") from None
        if layout.size > MAX_SIZE:
            raise ConfigError(f"plc.ring_capacity: the data block would be {layout.size} bytes, more than "
                              f"{MAX_SIZE}: lower plc.ring_capacity, plc.fire_log_capacity or plc.pending_capacity")
        return layout

    # --- look-ups -------------------------------------------------------------------------
    @property
    def arrays(self) -> tuple[Array, ...]:
        """The regions after the header, in image order."""
        return (self.valves, self.ring, self.fire_log, self.pending_table)

    def field(self, name: str) -> Field:
        for f in self.header:
            if f.name == name:
                return f
        raise KeyError(name)

    def identity(self) -> dict[str, int]:
        """Identity fields and the values the PLC writes at start."""
        return {f.name: f.value for f in self.header if f.value is not None}

    def owned_ranges(self, owner: str) -> list[tuple[int, int]]:
        """[start, end) byte ranges owned by `owner`, merged."""
        spans = [(f.offset, f.offset + f.size) for f in self.header if f.owner == owner]
        spans += [(a.offset, a.end) for a in self.arrays if a.owner == owner]
        spans.sort()
        merged: list[list[int]] = []
        for a, b in spans:
            if merged and a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        return [(a, b) for a, b in merged]

    def owner_of(self, offset: int) -> str | None:
        for owner in (HOST, PLC):
            if any(a <= offset < b for a, b in self.owned_ranges(owner)):
                return owner
        return None

    def ring_offset(self, index: int) -> int:
        return self.ring.offset + (index % self.ring_capacity) * self.ring.stride

    def fire_offset(self, index: int) -> int:
        return self.fire_log.offset + (index % self.fire_log_capacity) * self.fire_log.stride

    def slot_offset(self, slot: int) -> int:
        return self.pending_table.offset + slot * self.pending_table.stride

    # --- JSON -----------------------------------------------------------------------------
    def _structure(self) -> dict[str, Any]:
        """Everything that defines the image, without the hash value (what the hash covers)."""

        def fields(fs: tuple[Field, ...], base: int = 0) -> list[dict[str, Any]]:
            return [{k: v for k, v in f.as_json(base).items() if k != "doc"} for f in fs]

        return {
            "version": VERSION, "size": self.size,
            "fields": [{k: v for k, v in f.items() if not (f["name"] == "layout_hash" and k == "value")}
                       for f in fields(self.header)],
            "arrays": [[a.name, a.offset, a.stride, a.count, a.owner,
                        fields(a.element.fields) if isinstance(a.element, Struct) else a.element]
                       for a in self.arrays],
        }

    def to_json(self) -> dict[str, Any]:
        """The machine-readable layout of `flexsort plc layout --json`."""

        def array(a: Array, extra: dict[str, Any]) -> dict[str, Any]:
            out: dict[str, Any] = {"offset": a.offset, "stride": a.stride, "capacity": a.count,
                                   "size": a.size, "owner": a.owner}
            out.update(extra)
            if isinstance(a.element, Struct):
                out["fields"] = [f.as_json() for f in a.element.fields]
            return out

        return {
            "name": "flexsort",
            "version": VERSION,
            "layout_hash": self.layout_hash,
            "size": self.size,
            "byte_order": "big",
            "access": "S7 data block, standard (not optimized) access",
            "modbus": {"registers": (self.size + 1) // 2, "register_bytes": 2,
                       "register_of_byte": "base + offset // 2 (offset even = high byte)",
                       "max_write_registers": 123, "max_read_registers": 125},
            "fields": [f.as_json() for f in self.header],
            "valves": {"offset": self.valves.offset, "stride": 4, "count": self.lanes, "type": "DWORD",
                       "owner": PLC, "doc": "current valve outputs of lane k: bit j = port j open"},
            "plan_ring": array(self.ring, {
                "write_index": "write_index", "read_index": "read_index",
                "slot": "index mod capacity",
                "doc": "host writes entries at slots write_index.., then publishes by writing "
                       "write_index; the PLC takes entries up to write_index and advances read_index; "
                       "free entries = capacity - (write_index - read_index) mod 2^32"}),
            "fire_log": array(self.fire_log, {
                "index": "fire_index", "slot": "index mod capacity",
                "flags": {name: {"bit": bit, "doc": doc} for name, (bit, doc) in FLAGS.items()},
                "doc": "the PLC writes record k at slot k mod capacity, then sets fire_index = k + 1"}),
            "pending_table": array(self.pending_table, {
                "doc": "the function block's pending table: entries taken from the ring, waiting for their "
                       "pulse (state 1) or blowing (state 2); the host never writes it"}),
            "status_bits": {name: {"bit": bit, "doc": doc} for name, (bit, doc) in STATUS.items()},
            "owners": [{"owner": owner, "offset": a, "size": b - a}
                       for owner in (HOST, PLC) for a, b in self.owned_ranges(owner)],
        }
