"""`flexsort fuse`: NIR detections + depth frames → fused detections for `flexsort plan`."""
from __future__ import annotations

import argparse
import heapq
import json
import sys
from dataclasses import asdict
from itertools import count
from pathlib import Path
from typing import IO, Any, Iterator

from host.cli import UsageError, add_config_args, config_from_args

# host.fusion (scipy.optimize, skimage) is imported when the command runs, not when `flexsort`
# builds its parser: other commands should not pay for it.


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fuse", help="fuse NIR detections and depth frames into detections for `flexsort plan`",
        description="Match each NIR detection (class + 2-D box) with the piece the depth camera measured "
                    "(box a, b and height h), by encoder count and position, and write one fused detection "
                    "line per NIR detection: {id, encoder, lane, x_m, a_m, b_m, h_m, class, depth, flags, ...}. "
                    "A gangue the depth camera missed is planned from its NIR box (depth: false, flags: "
                    "[\"nir-only\"]) unless fusion.policy = \"both-agree\". Bad lines and frames are reported "
                    "on stderr and skipped; the stream goes on.",
        epilog="examples:\n"
               "  flexsort fuse --nir nir.jsonl --frames frames/ | flexsort plan\n"
               "  camera-driver | flexsort fuse --nir nir.jsonl --frames - --stats > fused.jsonl\n"
               "frames/: *.npy or 16-bit *.png height maps (depth_camera.unit_m per count), with index.csv "
               "(file,encoder) or 'enc<COUNT>' in each file name.\n"
               "A frame stream: per frame one JSON line {\"encoder\": N} and then one .npy array.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_args(p)
    p.add_argument("--nir", required=True, metavar="FILE|-", help="NIR detections, JSON lines (- for stdin)")
    p.add_argument("--frames", required=True, metavar="DIR|FILE|-",
                   help="depth frames: a folder, or a frame stream file (- for stdin)")
    p.add_argument("--out", metavar="FILE", help="write fused detections here (default: stdout)")
    p.add_argument("--stats", action="store_true", help="print counts (matched, NIR only, depth only, ...) on stderr at the end")
    p.set_defaults(func=run)


def _open(path: str, what: str) -> IO[bytes]:
    if path == "-":
        return sys.stdin.buffer
    try:
        return open(path, "rb")
    except OSError as e:
        raise UsageError(f"fuse: cannot open {what} {path}: {e.strerror}") from None


def _nir_events(stream: IO[bytes]) -> Iterator[tuple[int, str, Any]]:
    """(unwrapped encoder, "nir", decoded object or raw line) for each line; a line without a
    usable encoder keeps the previous key so it is reported in its place."""
    from host.fusion.fuser import EncoderUnwrapper

    unwrap = EncoderUnwrapper()
    key = -(2 ** 62)
    for raw in stream:
        if not raw.strip():
            continue
        try:
            obj: Any = json.loads(raw)
        except ValueError:
            obj = raw
        enc = obj.get("encoder") if isinstance(obj, dict) else None
        if isinstance(enc, int) and not isinstance(enc, bool):
            key = unwrap(enc)
        yield key, "nir", obj


def _frame_events(items: Iterator[Any]) -> Iterator[tuple[int, str, Any]]:
    from host.fusion.fuser import EncoderUnwrapper

    unwrap = EncoderUnwrapper()
    key = -(2 ** 62)
    last: int | None = None
    for item in items:
        if item.encoder is not None:
            k = unwrap(item.encoder)
            # an out-of-order frame keeps its place in the stream (the fuser rejects it)
            key = k if last is None or k >= last else key
            last = k if last is None else max(last, k)
        yield key, "frame", item


def run(args: argparse.Namespace) -> int:
    from host.fusion.frame_io import folder_frames, stream_frames
    from host.fusion.fuser import Fuser

    cfg = config_from_args(args)
    if args.nir == "-" and args.frames == "-":
        raise UsageError("fuse: --nir and --frames cannot both be stdin")
    nir = _open(args.nir, "NIR detections")
    frames_path = Path(args.frames)
    if args.frames != "-" and frames_path.is_dir():
        try:
            items = folder_frames(frames_path)
        except ValueError as e:
            raise UsageError(f"fuse: {e}") from None
    else:
        items = stream_frames(_open(args.frames, "frame stream"))
    try:
        out = open(args.out, "w", encoding="utf-8") if args.out else sys.stdout
    except OSError as e:
        raise UsageError(f"fuse: cannot write {args.out}: {e.strerror}") from None

    def report(message: str) -> None:
        print(f"flexsort fuse: {message}", file=sys.stderr, flush=True)

    fuser = Fuser(cfg, on_error=report)
    seq = count()
    merged = heapq.merge(((k, next(seq), kind, v) for k, kind, v in _nir_events(nir)),
                         ((k, next(seq), kind, v) for k, kind, v in _frame_events(items)))
    nir_line = 0
    for _, _, kind, payload in merged:
        if kind == "nir":
            nir_line += 1
            res = fuser.feed_nir(payload, where=f"line {nir_line}")
        elif payload.error is not None:
            fuser.stats.frame_errors += 1
            report(f"frame {payload.id}: {payload.error}; skipped")
            res = []
        else:
            res = fuser.feed_frame(payload.array, payload.encoder, frame_id=payload.id)
        _write(out, res)
    _write(out, fuser.flush())
    if args.stats:
        stats = fuser.stats.as_dict()
        stats["segmentation"] = asdict(fuser.segmenter.stats)
        print(json.dumps(stats), file=sys.stderr)
    if out is not sys.stdout:
        out.close()
    return 0


def _write(out: IO[str], records: list[dict]) -> None:
    if records:
        out.write("".join(json.dumps(r) + "\n" for r in records))
        out.flush()
