"""`flexsort fuse`: NIR detections + depth frames → fused detections for `flexsort plan`."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from typing import IO

from foundation.errors import UsageError
from host.commands.args import add_config_args, config_from_args
from host.fusion.frame_io import CameraFeed, add_camera_args
from host.line_feed import stop_on_signals

# host.fusion.fuser (scipy.optimize, skimage) is imported when the command runs, not when
# `flexsort` builds its parser: other commands should not pay for it.


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fuse", help="fuse NIR detections and depth frames into detections for `flexsort plan`",
        description="Match each NIR detection (class + 2-D box) with the piece the depth camera measured\n"
                    "(box a, b and height h), by encoder count and position, and write one fused detection\n"
                    "line per NIR detection: {id, encoder, lane, x_m, a_m, b_m, h_m, class, depth, flags, ...}.\n"
                    "A gangue the depth camera missed is planned from its NIR box (depth: false, flags:\n"
                    "[\"nir-only\"]) unless fusion.policy = \"both-agree\". Bad lines and frames are reported\n"
                    "on stderr and skipped; the stream goes on.",
        epilog="examples:\n"
               "  flexsort fuse --nir nir.jsonl --frames frames/ | flexsort plan\n"
               "  camera-driver | flexsort fuse --nir nir.jsonl --frames - --stats > fused.jsonl\n"
               "  flexsort fuse --nir tcp://0.0.0.0:5601 --frames tcp://0.0.0.0:5602 | flexsort plan\n"
               "frames/: *.npy or 16-bit *.png height maps (depth_camera.unit_m per count), or range frames of a "
               "pinhole camera (depth_camera.model = \"pinhole\": mm along the optical axis, 0 = no reading), with "
               "index.csv (file,encoder) or 'enc<COUNT>' in each file name.\n"
               "A frame stream: per frame one JSON line {\"encoder\": N} and then one .npy array; after a broken "
               "record the reader goes on at the next valid one.\n"
               "Ends when both inputs have ended; with a tcp:// input on SIGINT/SIGTERM.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_args(p)
    add_camera_args(p, required=True)
    p.add_argument("--out", metavar="FILE", help="write fused detections here (default: stdout)")
    p.add_argument("--stats", action="store_true", help="print counts (matched, NIR only, depth only, ...) on stderr at the end")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from host.fusion.fuser import Fuser

    cfg = config_from_args(args)

    def report(message: str) -> None:
        print(f"flexsort fuse: {message}", file=sys.stderr, flush=True)

    fuser = Fuser(cfg, on_error=report)
    cams = CameraFeed(fuser, report)
    notes = cams.open(args.nir, args.frames, "fuse")
    try:
        out = open(args.out, "w", encoding="utf-8") if args.out else sys.stdout
    except OSError as e:
        raise UsageError(f"fuse: cannot write {args.out}: {e.strerror}") from None
    for note in notes:
        report(note)
    with stop_on_signals(cams.close):
        for records in cams.fused(lambda: None, 1.0, args.sync_wait):
            _write(out, records)
    _write(out, fuser.flush())
    if args.stats:
        stats: dict[str, object] = {**fuser.stats.as_dict(),
                                    "segmentation": asdict(fuser.segmenter.stats)}
        print(json.dumps(stats), file=sys.stderr)
    if out is not sys.stdout:
        out.close()
    return 0


def _write(out: IO[str], records: list[dict]) -> None:
    if records:
        out.write("".join(json.dumps(r) + "\n" for r in records))
        out.flush()
