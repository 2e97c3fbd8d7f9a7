"""The camera inputs: depth frames (a folder of .npy / 16-bit .png files, or a stream of NPY
records) and NIR lines, opened and merged by encoder count for `flexsort fuse` and `flexsort serve`.

Folder: frames are taken in file-name order. The encoder count of each comes from
`index.csv` in the folder (columns `file,encoder`), or else from the file name
(`…enc<COUNT>…`, e.g. `000017_enc-123456.npy`).

Stream (a file, `-` or a TCP connection): records of one JSON header line
`{"encoder": N, "id": ...}` followed by one NPY array (`numpy.save` format), e.g. written by
`write_record`.

Every item is a `FrameItem`; one that cannot be read carries `error` instead of `array`,
so a bad file or record is reported and the stream goes on.

    cams = CameraFeed(fuser, report)
    notes = cams.open("nir.jsonl", "tcp://127.0.0.1:0", "serve")   # -> ["listening for ..."]
    for fused in cams.fused(tick, period_s, wait_s): ...            # lists of fused detections
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Callable, Iterator

import numpy as np

from host.line_feed import Feed, listen_address, open_input
from host.plan_stream import read_batches

if TYPE_CHECKING:
    from host.fusion.fuser import Fuser

FRAME_SUFFIXES = (".npy", ".png")
_ENC = re.compile(r"enc(-?\d+)")


@dataclass
class FrameItem:
    id: Any
    encoder: int | None
    array: np.ndarray | None = None
    error: str | None = None


def read_frame_file(path: Path) -> np.ndarray:
    """One frame file: .npy (any numeric dtype) or a 16-bit (or 8-bit) grayscale PNG."""
    if path.suffix.lower() == ".png":
        from PIL import Image

        with Image.open(path) as im:
            if im.mode not in ("I;16", "I;16B", "I;16L", "I", "L"):
                raise ValueError(f"PNG mode {im.mode}, expected 16-bit grayscale")
            return np.asarray(im)
    return np.load(path, allow_pickle=False)


def _index(folder: Path) -> dict[str, int] | None:
    idx = folder / "index.csv"
    if not idx.exists():
        return None
    out: dict[str, int] = {}
    with idx.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or not {"file", "encoder"} <= set(reader.fieldnames):
            raise ValueError(f"{idx}: needs columns file,encoder")
        for row in reader:
            try:
                out[row["file"]] = int(row["encoder"])
            except (TypeError, ValueError):
                raise ValueError(f"{idx}: encoder {row['encoder']!r} of {row['file']!r} is not an integer") from None
    return out


def folder_frames(folder: Path) -> Iterator[FrameItem]:
    """Frames of a folder in file-name order (ValueError at once for a bad index.csv)."""
    index = _index(folder)
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in FRAME_SUFFIXES)
    if index is not None:
        files = [p for p in files if p.name in index]

    def gen() -> Iterator[FrameItem]:
        for p in files:
            if index is not None:
                enc = index[p.name]
            else:
                m = _ENC.search(p.stem)
                if m is None:
                    yield FrameItem(p.name, None, error="no encoder count (no index.csv, no 'enc<COUNT>' in the name)")
                    continue
                enc = int(m.group(1))
            try:
                arr = read_frame_file(p)
            except Exception as e:  # a damaged file is reported, the stream goes on
                yield FrameItem(p.name, enc, error=f"cannot read: {type(e).__name__}: {e}")
                continue
            yield FrameItem(p.name, enc, arr)

    return gen()


NPY_MAGIC = b"\x93NUMPY"
HEADER_MAX = 4096  # a record header line is shorter than this


class _Reader:
    """The bytes of a stream not consumed yet, read in chunks as needed (`pos`: stream offset)."""

    def __init__(self, stream: IO[bytes]) -> None:
        self.stream = stream
        self._read1 = getattr(stream, "read1", stream.read)
        self.buf = bytearray()
        self.pos = 0  # stream offset of buf[0]
        self.eof = False

    def more(self, n: int | None = None) -> bool:
        """Read `n` more bytes (blocking until they are there or the stream ends; None: what comes)."""
        if self.eof:
            return False
        chunk = self._read1(65536) if n is None else self.stream.read(n)
        if not chunk:
            self.eof = True
            return False
        self.buf += chunk
        return True

    def fill(self, n: int) -> None:
        """At least `n` bytes buffered, unless the stream ends first."""
        while len(self.buf) < n and self.more(n - len(self.buf)):
            pass

    def take(self, n: int) -> bytes:
        data = bytes(self.buf[:n])
        del self.buf[:n]
        self.pos += len(data)
        return data

    def line(self) -> bytes:
        """The next line (with its newline; at most HEADER_MAX bytes; b"" at the end), not consumed."""
        i = self.buf.find(b"\n", 0, HEADER_MAX)
        while i < 0 and len(self.buf) < HEADER_MAX and self.more():
            i = self.buf.find(b"\n", 0, HEADER_MAX)
        return bytes(self.buf[:i + 1 if i >= 0 else min(len(self.buf), HEADER_MAX)])


def _header(line: bytes) -> tuple[dict, int]:
    """A record header line → (its object, encoder); ValueError/KeyError/TypeError if it is none."""
    meta = json.loads(line)
    enc = meta["encoder"]
    if isinstance(enc, bool) or not isinstance(enc, int):
        raise ValueError(f"encoder must be an integer (got {enc!r})")
    return meta, enc


def _record_start(buf: bytearray, lo: int, hi: int) -> int | None:
    """Offset in `buf[lo:hi]` of the first record start (a header line directly followed by an
    NPY array), or None."""
    q = buf.find(NPY_MAGIC, lo, hi)
    while q >= 0:
        if q > lo and buf[q - 1] == 0x0A:
            seg = bytes(buf[max(lo, q - HEADER_MAX):q])
            nl = seg.rfind(b"\n", 0, len(seg) - 1)
            seg_lo = nl + 1
            i = seg.find(b"{", seg_lo)
            while i >= 0:
                try:
                    _header(seg[i:])
                    return q - len(seg) + i
                except (ValueError, KeyError, TypeError, IndexError, RecursionError):
                    i = seg.find(b"{", i + 1)
        q = buf.find(NPY_MAGIC, q + 1, hi)
    return None


def _resync(r: _Reader, first: int) -> int:
    """Skip to the next record start at or after byte `first` of the buffer (or to the stream's
    end) → the number of bytes skipped."""
    looked = first
    while True:
        at = _record_start(r.buf, max(first, looked - HEADER_MAX - len(NPY_MAGIC)), len(r.buf))
        if at is not None:
            return len(r.take(at))
        looked = len(r.buf)
        if not r.more():
            return len(r.take(len(r.buf)))


def stream_frames(stream: IO[bytes]) -> Iterator[FrameItem]:
    """Frames of a record stream until its end. A damaged record (a bad header, an array cut
    short or unreadable) is one item with `error` saying what was skipped, and the reader goes
    on at the next valid record header (a JSON line directly followed by an NPY array)."""
    r = _Reader(stream)
    n = 0
    while True:
        at = r.pos
        header = r.line()
        if not header:
            return
        if not header.strip():
            r.take(len(header))
            continue
        n += 1
        try:
            meta, enc = _header(header)
        except (ValueError, KeyError, TypeError, IndexError, RecursionError) as e:
            skipped = _resync(r, 1)
            yield FrameItem(n, None, error=f"bad record header ({_why(e)}) at byte {at}; "
                                           f"{skipped} bytes skipped to {_next(r)}")
            continue
        r.take(len(header))
        ident = meta.get("id", n)
        try:
            arr, short = _read_npy(r)
        except Exception as e:
            skipped = _resync(r, 0)
            yield FrameItem(ident, enc, error=f"cannot read the array ({type(e).__name__}: {e}); "
                                              f"{skipped} more bytes skipped to {_next(r)}")
            continue
        if short is not None:
            yield FrameItem(ident, enc, error=short)
            continue
        yield FrameItem(ident, enc, arr)


def _next(r: _Reader) -> str:
    return "the end of the stream" if r.eof and not r.buf else f"the next record (byte {r.pos})"


def _why(e: Exception) -> str:
    if isinstance(e, UnicodeDecodeError):
        return "not text"
    if isinstance(e, KeyError):
        return f"no field {e}"
    if isinstance(e, (TypeError, IndexError)):
        return "not a JSON object"
    return str(e)


def _read_npy(r: _Reader) -> tuple[np.ndarray | None, str | None]:
    """One NPY array → (array, None), or (None, why) for an array cut short (the next record
    starts inside it, or the stream ends): the reader is then at the next record."""
    fmt = np.lib.format
    r.fill(12)  # magic, version, the header's length (2 bytes in version 1, 4 in 2)
    if len(r.buf) >= 12 and r.buf[:6] == NPY_MAGIC:
        size = (int.from_bytes(r.buf[8:10], "little") + 10 if r.buf[6] == 1
                else int.from_bytes(r.buf[8:12], "little") + 12)
        r.fill(min(size, 1 << 20))
    head = io.BytesIO(bytes(r.buf[:1 << 20]))
    version = fmt.read_magic(head)
    if version == (1, 0):
        shape, fortran, dtype = fmt.read_array_header_1_0(head)
    elif version == (2, 0):
        shape, fortran, dtype = fmt.read_array_header_2_0(head)
    else:
        raise ValueError(f"NPY version {version} not supported")
    if dtype.hasobject:
        raise ValueError("object arrays are not frames")
    h = head.tell()
    n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    r.fill(h + n)
    cut = _record_start(r.buf, h, min(len(r.buf), h + n + HEADER_MAX))
    if cut is not None and cut < h + n:
        r.take(cut)
        return None, f"record cut short ({cut - h} of {n} array bytes); resynchronised on the next record (byte {r.pos})"
    if len(r.buf) < h + n:
        got = len(r.buf) - h
        r.take(len(r.buf))
        return None, f"stream ended inside an array ({got} of {n} bytes)"
    data = r.take(h + n)
    arr = np.frombuffer(data, dtype=dtype, offset=h)
    return (arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)), None


def write_record(stream: IO[bytes], frame: np.ndarray, encoder: int, ident: Any = None) -> None:
    """Append one frame to a record stream (see `stream_frames`)."""
    head = {"encoder": int(encoder)}
    if ident is not None:
        head["id"] = ident
    stream.write((json.dumps(head) + "\n").encode())
    np.lib.format.write_array(stream, np.asarray(frame), allow_pickle=False)


# --- the camera inputs of `flexsort fuse` and `flexsort serve` ------------------------------
LISTEN = "tcp://"
SYNC_WAIT_S = 0.05


def _seconds(text: str) -> float:
    """An argparse type: a finite number of seconds >= 0."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (v >= 0 and v != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0 (got {text!r})")
    return v


def add_camera_args(p: argparse.ArgumentParser, required: bool) -> None:
    """`--nir`, `--frames` and `--sync-wait`."""
    p.add_argument("--nir", required=required, metavar="FILE|-|tcp://HOST:PORT",
                   help="NIR detections, JSON lines: a file, - for stdin, or tcp://HOST:PORT to listen there for "
                        "the camera's connections (port 0: a free one, named on stderr)")
    p.add_argument("--frames", required=required, metavar="DIR|FILE|-|tcp://HOST:PORT",
                   help="depth frames: a folder of .npy/.png frames, a frame stream file, - for a frame stream on "
                        "stdin, or tcp://HOST:PORT to listen there for frame-stream connections")
    p.add_argument("--sync-wait", type=_seconds, default=SYNC_WAIT_S, metavar="S",
                   help="the two inputs are fused in encoder order: a file waits for the other input as long as it "
                        "takes; a live stream (pipe, TCP) waits at most S seconds for a quiet one "
                        f"(default {SYNC_WAIT_S})")


def read_nir_lines(stream: IO[bytes]) -> Iterator[Any]:
    """The decoded objects of a NIR line stream (a line that is not JSON as it is, for the
    Fuser to report); blank lines are dropped."""
    for batch in read_batches(stream):
        for raw in batch:
            if raw.strip():
                try:
                    yield json.loads(raw)
                except (ValueError, RecursionError):
                    yield raw


def encoder_keys() -> tuple[Callable[[Any], int], Callable[[FrameItem], int]]:
    """Merge keys of NIR objects and FrameItems on one unwrapped encoder axis. An item without
    a usable count keeps its input's last key (so it is reported in its place); an
    out-of-order frame keeps its place too (the Fuser rejects it)."""
    from host.fusion.fuser import EncoderUnwrapper

    unwrap = EncoderUnwrapper()
    start = -(2 ** 62)
    nir_at, frame_at = [start], [start]  # last key
    frame_top: list[int | None] = [None]  # frames: the largest count seen

    def nir_key(obj: Any) -> int:
        enc = obj.get("encoder") if isinstance(obj, dict) else None
        if isinstance(enc, int) and not isinstance(enc, bool):
            nir_at[0] = unwrap(enc)
        return nir_at[0]

    def frame_key(item: FrameItem) -> int:
        if item.encoder is not None:
            k = unwrap(item.encoder)
            top = frame_top[0]
            if top is None or k >= top:
                frame_at[0] = k
            frame_top[0] = k if top is None else max(top, k)
        return frame_at[0]

    return nir_key, frame_key


class CameraFeed:
    """The NIR and depth-frame inputs (a file, a folder, stdin or a TCP listener each), read by
    threads, merged by encoder count and fed to `fuser`; bad lines and frames are reported
    through `report` (one line each) and skipped."""

    def __init__(self, fuser: "Fuser", report: Callable[[str], None]) -> None:
        self.fuser, self.report = fuser, report
        self.feed = Feed(note=report)
        nir_key, frame_key = encoder_keys()
        self.nir = self.feed.source("nir", read_nir_lines, nir_key, maxsize=4096)
        self.frames = self.feed.source("frames", stream_frames, frame_key, maxsize=4)
        self.nir_lines = 0

    def open(self, nir: str, frames: str, command: str) -> list[str]:
        """Open both inputs (a UsageError naming what is wrong); a note per TCP listener."""
        from foundation.errors import UsageError

        if nir == "-" and frames == "-":
            raise UsageError(f"{command}: --nir and --frames cannot both be stdin")
        listen = [(spec, source, what) for spec, source, what in
                  ((nir, self.nir, "NIR detections"), (frames, self.frames, "depth frames")) if spec.startswith(LISTEN)]
        addresses = [listen_address(spec[len(LISTEN):], f"{command}: --{source.name} {spec!r}",
                                    f"{LISTEN}127.0.0.1:5601") for spec, source, _ in listen]
        if not nir.startswith(LISTEN):
            self.nir.add_stream(open_input(nir, command, "NIR detections"))
        if not frames.startswith(LISTEN):
            path = Path(frames)
            if frames != "-" and path.is_dir():
                try:
                    items = folder_frames(path)
                except ValueError as e:
                    raise UsageError(f"{command}: {e}") from None
                self.frames.add_items(lambda: items)
            else:
                self.frames.add_stream(open_input(frames, command, "frame stream"))
        notes = []
        for (spec, source, what), (host, port) in zip(listen, addresses):
            try:
                bound = source.listen(host, port)
            except OSError as e:
                raise UsageError(f"{command}: cannot listen on {spec}: {e.strerror or e}") from None
            notes.append(f"listening for {what} on {LISTEN}{bound[0]}:{bound[1]}")
        return notes

    def fused(self, tick: Callable[[], None], period_s: float, wait_s: float | None) -> Iterator[list[dict]]:
        """The fused detections each input item decides (often none), as the inputs come; ends
        when both inputs have ended or on close() (then call `fuser.flush()`)."""
        for name, item in self.feed.events(tick, period_s, wait_s):
            if name == "nir":
                self.nir_lines += 1
                yield self.fuser.feed_nir(item, where=f"line {self.nir_lines}")
            elif item.error is not None:
                self.fuser.stats.frame_errors += 1
                self.report(f"frame {item.id}: {item.error}; skipped")
                yield []
            else:
                yield self.fuser.feed_frame(item.array, item.encoder, frame_id=item.id)

    def close(self) -> None:
        self.feed.close()
