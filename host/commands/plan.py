"""`flexsort plan`: detections (JSON lines) → blow plans (JSON lines)."""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Sequence
from typing import IO

from host.commands.args import add_config_args, config_from_args
from host.line_feed import open_input
from host.plan_stream import LinePlanner, read_batches
from host.planner import Planner


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan", help="plan the blow of every gangue (JSON lines in and out)",
        description="Read fused detections as JSON lines and write one plan line per input line, "
                    "in order. In: {id, class, encoder, lane, x_m, a_m, b_m, h_m}. Out: the blow plan; "
                    "coal is answered {id, lane, class}; a bad line {id, line, error}.",
        epilog="example: flexsort plan config/samples/detections.jsonl | flexsort plc download --plc s7://127.0.0.1?db=1 -")
    add_config_args(p)
    p.add_argument("input", nargs="?", default="-", metavar="FILE|-", help="detections (default: stdin)")
    p.add_argument("--summary", action="store_true", help="print a summary table instead of the plan lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Plan the input batch by batch as it comes; each batch's lines are written at once."""
    cfg = config_from_args(args)
    planner = LinePlanner(Planner(cfg))
    stream = open_input(args.input, "plan")
    out = sys.stdout
    summary = Summary() if args.summary else None
    for lines in read_batches(stream):
        results = planner.plan_lines(lines)
        if summary is not None:
            summary.add(results)
        elif results:
            out.write("\n".join(results) + "\n")
            out.flush()  # a lone line on a pipe is answered now, not when a buffer fills
    if summary is not None:
        summary.print(out, cfg.belt.speed_mps)
    return 0


class Summary:
    """Counts and spreads of a plan run, for `--summary`."""

    def __init__(self) -> None:
        self.kinds: Counter[str] = Counter()
        self.postures: Counter[str] = Counter()
        self.ports: list[int] = []
        self.blow: list[float] = []
        self.saturated = 0

    def add(self, results: list[str]) -> None:
        """Count one batch of out lines."""
        for line in results:
            rec = json.loads(line)
            if "error" in rec:
                self.kinds["error"] += 1
            elif rec.get("class") == "coal":
                self.kinds["coal"] += 1
            else:
                self.kinds["gangue"] += 1
                self.postures[rec["posture"]] += 1
                self.ports.append(rec["ports"])
                self.blow.append(rec["blow_s"])
                self.saturated += rec["saturated"]

    def print(self, out: IO[str], speed: float) -> None:
        """The table, one `name  value` row a line."""
        def spread(v: Sequence[float], scale: float = 1.0) -> str:
            if not v:
                return "-"
            s = sorted(v)
            return f"{s[0] * scale:.1f} / {s[len(s) // 2] * scale:.1f} / {s[-1] * scale:.1f}"

        rows = [
            ("belt speed (m/s)", f"{speed:.2f}"),
            ("gangue planned", str(self.kinds["gangue"])),
            ("coal (no plan)", str(self.kinds["coal"])),
            ("bad lines", str(self.kinds["error"])),
            ("postures flat/oblate/vertical",
             f"{self.postures['flat']}/{self.postures['oblate']}/{self.postures['vertical']}"),
            ("ports min / median / max", spread(self.ports)),
            ("blow ms min / median / max", spread(self.blow, 1e3)),
            ("saturated plans", str(self.saturated)),
        ]
        width = max(len(r[0]) for r in rows)
        for k, v in rows:
            out.write(f"{k:<{width}}  {v}\n")
