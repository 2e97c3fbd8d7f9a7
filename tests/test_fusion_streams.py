"""The frame-stream reader: short and corrupt records are reported and skipped, nothing good lost."""
from __future__ import annotations

import io

import numpy as np

from host.fusion.frame_io import stream_frames, write_record


def record(frame: np.ndarray, encoder: int, ident: str) -> bytes:
    buf = io.BytesIO()
    write_record(buf, frame, encoder, ident)
    return buf.getvalue()


FRAMES = [np.arange(k, k + 48 * 64, dtype=np.uint16).reshape(48, 64) for k in range(8)]


def test_a_record_cut_short_in_the_middle_loses_only_itself():
    recs = [record(f, 100 * k, f"f{k}") for k, f in enumerate(FRAMES)]
    recs[2] = recs[2][:len(recs[2]) // 3]  # cut inside its array
    recs[5] = recs[5][:20]  # cut inside its header
    items = list(stream_frames(io.BytesIO(b"".join(recs))))
    good = [i for i in items if i.error is None]
    assert [i.id for i in good] == ["f0", "f1", "f3", "f4", "f6", "f7"]
    for i in good:
        assert np.array_equal(i.array, FRAMES[int(i.id[1:])])
    bad = [i for i in items if i.error is not None]
    assert len(bad) == 2
    assert bad[0].id == "f2" and "cut short" in bad[0].error and "resynchronised" in bad[0].error
    assert "bad record header" in bad[1].error and "bytes skipped" in bad[1].error


def test_garbage_between_records_and_a_missing_array_are_one_report_each():
    data = (record(FRAMES[0], 1, "a") + b"\x00\xff" * 5000 + record(FRAMES[1], 2, "b")
            + b'{"encoder": 3, "id": "no-array"}\n' + record(FRAMES[2], 4, "c"))
    items = list(stream_frames(io.BytesIO(data)))
    assert [(i.id, i.error is None) for i in items] == [("a", True), (2, False), ("b", True),
                                                        ("no-array", False), ("c", True)]


class Trickle(io.RawIOBase):
    """A pipe that hands out a few bytes per read (as a socket may)."""

    def __init__(self, data: bytes, step: int = 997) -> None:
        self.data, self.at, self.step = data, 0, step

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        n = min(len(b), self.step, len(self.data) - self.at)
        b[:n] = self.data[self.at:self.at + n]
        self.at += n
        return n


def test_the_reader_resynchronises_on_a_trickling_stream():
    recs = [record(f, 100 * k, f"f{k}") for k, f in enumerate(FRAMES)]
    recs[3] = recs[3][:-100]
    items = list(stream_frames(io.BufferedReader(Trickle(b"".join(recs)))))
    assert [i.id for i in items if i.error is None] == ["f0", "f1", "f2", "f4", "f5", "f6", "f7"]


def test_a_header_split_across_reads_is_read_whole():
    recs = b"".join(record(f, 100 * k, f"f{k}") for k, f in enumerate(FRAMES))
    for step in (1, 7, 61, 200):
        items = list(stream_frames(io.BufferedReader(Trickle(recs, step), buffer_size=step)))
        assert [i.error for i in items] == [None] * len(FRAMES), step
