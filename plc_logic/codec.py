"""Byte codec of the data block, derived from `plc_logic.layout.Layout`: header fields, plan
entries and fire-log records to and from the big-endian image (bytes, bytearray, memoryview)."""
from __future__ import annotations

import struct
from typing import NamedTuple

from plc_logic.layout import FIRE_RECORD, HOST, PLAN_ENTRY, PLC, Field, Layout


Buffer = bytes | bytearray | memoryview  # an image or a part of one


class PlanEntry(NamedTuple):
    """One plan-ring entry (field order of the NamedTuple, not of the bytes)."""

    seq: int
    lane: int
    fire_pulse: int
    port_mask: int
    duration_us: int


class FireRecord(NamedTuple):
    """One fire-log record."""

    seq: int
    lane: int
    flags: int
    port_mask: int
    fire_pulse: int
    on_pulse: int
    off_pulse: int
    duration_us: int

    def as_dict(self) -> dict[str, int]:
        return self._asdict()


def wrap_i32(v: int) -> int:
    """Signed 32-bit two's-complement wrap."""
    return ((v + 0x80000000) & 0xFFFFFFFF) - 0x80000000


def _contiguous_struct(fields: list[Field]) -> tuple[int, struct.Struct]:
    """(start offset, Struct) packing `fields` (sorted by offset) with padding between them."""
    fields = sorted(fields, key=lambda f: f.offset)
    fmt, off = [">"], fields[0].offset
    for f in fields:
        fmt.append("x" * (f.offset - off) + f.fmt)
        off = f.offset + f.size
    return fields[0].offset, struct.Struct("".join(fmt))


class Codec:
    """Reads and writes one layout's image. Plan entries and records as NamedTuples."""

    def __init__(self, layout: Layout):
        self.layout = layout
        self._field = {f.name: (f.offset, struct.Struct(">" + f.fmt)) for f in layout.header}
        self._entry = struct.Struct(PLAN_ENTRY.fmt)
        self._record = struct.Struct(FIRE_RECORD.fmt)
        # entry/record bytes order -> NamedTuple order
        self._entry_names = [f.name for f in PLAN_ENTRY.fields]
        self._record_names = [f.name for f in FIRE_RECORD.fields]
        assert set(PlanEntry._fields) <= set(self._entry_names)
        assert self._record_names and set(FireRecord._fields) == set(self._record_names)
        self.host_fields = [f for f in layout.header if f.owner == HOST]
        self.plc_fields = [f for f in layout.header if f.owner == PLC]
        # the PLC state block the function block writes each scan (read_index .. watchdog_us)
        plc_state = [f for f in self.plc_fields if f.value is None]
        self.plc_state_names = [f.name for f in sorted(plc_state, key=lambda f: f.offset)]
        self.plc_state_offset, self.plc_state = _contiguous_struct(plc_state)
        self.plc_state_size = self.plc_state.size
        for f in self.host_fields:  # the host block must not sit inside the PLC state block
            assert not self.plc_state_offset <= f.offset < self.plc_state_offset + self.plc_state.size
        self.host_offset, self.host_block = _contiguous_struct(self.host_fields)
        self.host_block_names = [f.name for f in sorted(self.host_fields, key=lambda f: f.offset)]
        self.header_size = max(f.offset + f.size for f in layout.header)

    # --- header fields ----------------------------------------------------------------------
    def get(self, buf: Buffer, name: str, base: int = 0) -> int:
        """Field `name` from `buf`, where buf[0] is image byte `base`."""
        off, s = self._field[name]
        return s.unpack_from(buf, off - base)[0]

    def set(self, buf: bytearray | memoryview, name: str, value: int, base: int = 0) -> None:
        off, s = self._field[name]
        s.pack_into(buf, off - base, value)

    def header(self, buf: Buffer, base: int = 0) -> dict[str, int]:
        """Every header field present in `buf` (image bytes from `base`)."""
        end = base + len(buf)
        return {f.name: self.get(buf, f.name, base) for f in self.layout.header
                if base <= f.offset and f.offset + f.size <= end}

    def write_identity(self, image: bytearray) -> None:
        for name, value in self.layout.identity().items():
            self.set(image, name, value)

    def identity_problems(self, buf: Buffer, base: int = 0) -> list[str]:
        """What differs from this layout's identity in `buf` (empty when it matches)."""
        out = []
        for name, want in self.layout.identity().items():
            got = self.get(buf, name, base)
            if got != want:
                out.append(f"{name} is {got:#x}, expected {want:#x}" if name in ("magic", "layout_hash")
                           else f"{name} is {got}, expected {want}")
        return out

    def new_image(self) -> bytearray:
        """A zeroed image with the identity written (what a PLC holds after start)."""
        image = bytearray(self.layout.size)
        self.write_identity(image)
        return image

    # --- plan entries -------------------------------------------------------------------------
    def encode_entry(self, e: PlanEntry) -> bytes:
        return self._entry.pack(e.seq & 0xFFFFFFFF, wrap_i32(e.fire_pulse), e.port_mask & 0xFFFFFFFF,
                                e.duration_us, e.lane, 0)

    def encode_entries(self, entries: list[PlanEntry]) -> bytes:
        pack = self._entry.pack
        return b"".join(pack(e.seq & 0xFFFFFFFF, wrap_i32(e.fire_pulse), e.port_mask & 0xFFFFFFFF,
                             e.duration_us, e.lane, 0) for e in entries)

    def decode_entry(self, buf: Buffer, offset: int) -> PlanEntry:
        seq, pulse, mask, dur, lane, _ = self._entry.unpack_from(buf, offset)
        return PlanEntry(seq, lane, pulse, mask, dur)

    def ring_entry(self, image: Buffer, index: int) -> PlanEntry:
        return self.decode_entry(image, self.layout.ring_offset(index))

    # --- fire log -----------------------------------------------------------------------------
    def encode_record(self, r: FireRecord) -> bytes:
        return self._record.pack(r.seq, r.lane, r.flags, r.port_mask, r.fire_pulse, r.on_pulse,
                                 r.off_pulse, r.duration_us)

    def write_record(self, image: bytearray, index: int, r: FireRecord) -> None:
        self._record.pack_into(image, self.layout.fire_offset(index), r.seq, r.lane, r.flags,
                               r.port_mask, r.fire_pulse, r.on_pulse, r.off_pulse, r.duration_us)

    def decode_record(self, buf: Buffer, offset: int) -> FireRecord:
        return FireRecord(*self._record.unpack_from(buf, offset))

    def fire_record(self, image: Buffer, index: int) -> FireRecord:
        return self.decode_record(image, self.layout.fire_offset(index))

    # --- valves -------------------------------------------------------------------------------
    def valves(self, buf: Buffer, base: int = 0) -> list[int]:
        v = self.layout.valves
        return list(struct.unpack_from(f">{v.count}I", buf, v.offset - base))

    def set_valves(self, image: bytearray, masks: list[int]) -> None:
        v = self.layout.valves
        struct.pack_into(f">{v.count}I", image, v.offset, *masks)
