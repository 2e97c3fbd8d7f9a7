"""Reading depth frames: a folder of .npy / 16-bit .png files, or a stream of NPY records.

Folder: frames are taken in file-name order. The encoder count of each comes from
`index.csv` in the folder (columns `file,encoder`), or else from the file name
(`…enc<COUNT>…`, e.g. `000017_enc-123456.npy`).

Stream (`-` or a pipe): records of one JSON header line `{"encoder": N, "id": ...}` followed
by one NPY array (`numpy.save` format), e.g. written by `write_record`.

Every item is a `FrameItem`; one that cannot be read carries `error` instead of `array`,
so a bad file is reported and the stream goes on.
"""
from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Iterator

import numpy as np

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


def stream_frames(stream: IO[bytes]) -> Iterator[FrameItem]:
    """Frames of a record stream; stops at its end or at a record it cannot resynchronise after."""
    n = 0
    while True:
        header = stream.readline()
        if not header:
            return
        if not header.strip():
            continue
        n += 1
        try:
            meta = json.loads(header)
            enc = meta["encoder"]
            if isinstance(enc, bool) or not isinstance(enc, int):
                raise ValueError(f"encoder must be an integer (got {enc!r})")
        except (ValueError, KeyError, TypeError) as e:
            yield FrameItem(n, None, error=f"bad record header ({e}); stream stopped")
            return
        ident = meta.get("id", n)
        try:
            arr = _read_npy(stream)
        except Exception as e:
            yield FrameItem(ident, enc, error=f"cannot read the array ({type(e).__name__}: {e}); stream stopped")
            return
        yield FrameItem(ident, enc, arr)


def _read_npy(stream: IO[bytes]) -> np.ndarray:
    """One NPY array from a pipe (numpy's read_array wants a seekable file)."""
    fmt = np.lib.format
    version = fmt.read_magic(stream)
    if version == (1, 0):
        shape, fortran, dtype = fmt.read_array_header_1_0(stream)
    elif version == (2, 0):
        shape, fortran, dtype = fmt.read_array_header_2_0(stream)
    else:
        raise ValueError(f"NPY version {version} not supported")
    if dtype.hasobject:
        raise ValueError("object arrays are not frames")
    n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    data = stream.read(n)
    if len(data) != n:
        raise ValueError(f"stream ended inside an array ({len(data)} of {n} bytes)")
    arr = np.frombuffer(data, dtype=dtype)
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)


def write_record(stream: IO[bytes], frame: np.ndarray, encoder: int, ident: Any = None) -> None:
    """Append one frame to a record stream (see `stream_frames`)."""
    head = {"encoder": int(encoder)}
    if ident is not None:
        head["id"] = ident
    stream.write((json.dumps(head) + "\n").encode())
    np.lib.format.write_array(stream, np.asarray(frame), allow_pickle=False)
