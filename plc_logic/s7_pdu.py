"""The S7 requests that can change a data block, read off an ISO-on-TCP frame (sans-I/O), and
the answers the soft PLC gives them (README "Soft PLC hardening").

A frame is TPKT (4 bytes: 3, 0, length) + COTP DT (3 bytes: 2, 0xF0, 0x80) + the S7 PDU. The S7
PDU: a header (10 bytes for a job, 12 for an ack), the parameters, the data. A "write var" job
(function 0x05) carries n 12-byte item addresses and then n data items (return code, transport
size, length, bytes, a fill byte after odd lengths but the last); its ack carries one return
code per item. The block-download functions (request 0x1A, block 0x1B, ended 0x1C) and an ACK_DATA
from the client (its side of a PLC-driven download) can also write a block.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

JOB, ACK_DATA = 0x01, 0x03
WRITE_VAR = 0x05
DOWNLOAD = {0x1A: "request download", 0x1B: "download block", 0x1C: "download ended"}
AREA_DB = 0x84
# transport sizes of an item address (word length) -> bytes per element
WORD_BYTES = {0x01: 1, 0x02: 1, 0x03: 1, 0x04: 2, 0x05: 2, 0x06: 4, 0x07: 4, 0x08: 4}
BIT = 0x01
# item return codes of a write ack
OK, ACCESS_DENIED, BAD_ADDRESS, TYPE_NOT_SUPPORTED, NO_OBJECT = 0xFF, 0x03, 0x05, 0x06, 0x0A
_HEAD = struct.Struct(">BBHHHH")  # protocol id, PDU type, reserved, sequence, parameter length, data length
PREFIX = 7  # TPKT + COTP DT


class WriteItem(NamedTuple):
    area: int
    db: int
    offset: int  # byte address
    bit: int | None  # the bit of a BIT write, else None
    data: bytes


class Job(NamedTuple):
    pdu_type: int
    sequence: int
    function: int | None
    items: list[WriteItem]  # of a write var job (empty otherwise)
    malformed: str  # why a write var job cannot be read ("" when it can)


def parse(frame: bytes) -> Job | None:
    """The S7 job in an ISO-on-TCP data frame (None: not an S7 PDU, e.g. the connection setup)."""
    if len(frame) < PREFIX + 10 or frame[5] != 0xF0 or frame[PREFIX] != 0x32:
        return None
    pdu = frame[PREFIX:]
    _, kind, _, seq, plen, dlen = _HEAD.unpack_from(pdu)
    head = 12 if kind in (2, ACK_DATA) else 10
    params = pdu[head:head + plen]
    function = params[0] if params else None
    if kind != JOB or function != WRITE_VAR:
        return Job(kind, seq, function, [], "")
    data = pdu[head + plen:head + plen + dlen]
    try:
        return Job(kind, seq, function, _items(params, data), "")
    except (ValueError, IndexError, struct.error) as e:
        return Job(kind, seq, function, [], str(e) or "truncated")


def _items(params: bytes, data: bytes) -> list[WriteItem]:
    n = params[1]
    if len(params) < 2 + 12 * n:
        raise ValueError(f"{n} items announced, {(len(params) - 2) // 12} addresses present")
    out, pos = [], 0
    for k in range(n):
        spec = params[2 + 12 * k:14 + 12 * k]
        if spec[0] != 0x12 or spec[2] != 0x10:
            raise ValueError(f"item {k + 1}: not an S7-any address")
        size, count, db, area = spec[3], int.from_bytes(spec[4:6], "big"), int.from_bytes(spec[6:8], "big"), spec[8]
        address = int.from_bytes(spec[9:12], "big")
        _, tsize, length = struct.unpack_from(">BBH", data, pos)
        nbytes = length if tsize in (0x07, 0x09) else (length + 7) // 8
        value = data[pos + 4:pos + 4 + nbytes]
        if len(value) != nbytes:
            raise ValueError(f"item {k + 1}: data truncated")
        pos += 4 + nbytes + (nbytes % 2 if k < n - 1 else 0)
        if size not in WORD_BYTES:
            raise ValueError(f"item {k + 1}: transport size {size:#x} not supported")
        if size == BIT:
            out.append(WriteItem(area, db, address >> 3, address & 7, value[:1]))
        else:
            want = count * WORD_BYTES[size]
            if want != nbytes:
                raise ValueError(f"item {k + 1}: {nbytes} data bytes for {count} elements of {WORD_BYTES[size]}")
            out.append(WriteItem(area, db, address >> 3, None, value))
    return out


def frame(pdu: bytes) -> bytes:
    """An S7 PDU in its TPKT + COTP DT frame."""
    return struct.pack(">BBH", 3, 0, len(pdu) + PREFIX) + b"\x02\xf0\x80" + pdu


def write_ack(sequence: int, codes: list[int]) -> bytes:
    """The ack of a write var job: one return code per item."""
    return frame(struct.pack(">BBHHHHBB", 0x32, ACK_DATA, 0, sequence, 2, len(codes), 0, 0)
                 + bytes((WRITE_VAR, len(codes))) + bytes(codes))


def error_ack(sequence: int, function: int | None, error: int = 0x8104) -> bytes:
    """A refusal of the whole job (error class and code; 0x8104: function not available)."""
    params = bytes((function,)) if function is not None else b""
    return frame(struct.pack(">BBHHHHH", 0x32, ACK_DATA, 0, sequence, len(params), 0, error) + params)
