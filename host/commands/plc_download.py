"""`flexsort plc download`: plan lines into the PLC's plan ring; with --wait, every plan's fate."""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from foundation.config import Config
from foundation.errors import UsageError
from host.commands.args import config_from_args
from host.commands.plc_common import Say, Session, URLS, action, add_action, plc_url
from host.download import Downloader, PlanLines, lost_json, record_json
from host.download_core import Plan
from host.line_feed import LineFeed, open_input
from host.transport import open_transport
from plc_logic.codec import FireRecord, wrap_i32
from plc_logic.layout import Layout


def add(psub: argparse._SubParsersAction) -> None:
    p = add_action(psub, "download", run, help="download plans (flexsort plan lines) into the PLC",
                   description="Read plan lines (the output of `flexsort plan`), check the PLC's identity, "
                               "write the entries into the plan ring and publish them. Coal and error "
                               "lines are skipped with a note on stderr. Without --wait it exits 0 once "
                               "everything is published; the PLC's watchdog cancels what is pending when "
                               "this command's heartbeat stops, so use --wait for plans due later than "
                               "plc.watchdog_s. With --wait it prints every plan's fate as a JSON line "
                               "(a fire-log record, or outcome `lost` with the reason), one summary line "
                               "per fate on stderr, and exits 1 unless every plan fired as planned.",
                   epilog=f"URLs: {URLS}. Exit status: 0 done, 1 a runtime failure or a plan that did not "
                          "fire as planned (named on stderr), 2 a usage or configuration error. "
                          "example: flexsort plan dets.jsonl | "
                          "flexsort plc download --plc s7://192.168.0.10?db=100 --wait -")
    p.add_argument("--plc", required=True, metavar="URL", help="the PLC")
    p.add_argument("input", nargs="?", default="-", metavar="FILE|-", help="plan lines (default: stdin)")
    p.add_argument("--wait", action="store_true",
                   help="keep the heartbeat, wait for the fire log and print each plan's fate (JSON lines)")
    p.add_argument("--wait-timeout", type=float, default=60.0, metavar="S",
                   help="with --wait: give up after S seconds (default 60)")


def print_json(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def print_record(rec: FireRecord, ident: Any) -> None:
    print_json(record_json(rec, ident))


def print_lost(plan: Plan, reason: str, why: str) -> None:
    print_json(lost_json(plan, reason, why))


@action("plc download")
def run(args: argparse.Namespace, session: Session) -> int:
    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    url = plc_url(args.plc, cfg, "plc download")
    if not (math.isfinite(args.wait_timeout) and args.wait_timeout > 0):
        raise UsageError(f"plc download: --wait-timeout must be a number of seconds > 0 (got {args.wait_timeout})")
    say = session.say
    stream = open_input(args.input, "plc download")
    parser = PlanLines(layout.lanes, say)
    dl = session.downloader(Downloader(open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s), layout, cfg,
                                       note=say, on_lost=print_lost if args.wait else None),
                            every_plan_logged=args.wait)
    published, first, pulses = 0, None, []
    feed = LineFeed()
    feed.add_stream(stream)
    try:
        dl.connect()
        for batch in feed.batches(dl.tick, cfg.plc.heartbeat_s):
            plans = parser.parse(batch)
            if not plans:
                continue
            seqs = dl.run_batch(plans)
            first = seqs[0] if first is None else first
            published += len(seqs)
            pulses += [p[1] for p in plans]
            if args.wait:
                for rec, ident in dl.poll():
                    print_record(rec, ident)
        say(f"published {published} plans" + (f" (seq {first}..{((dl.write_index or 0) - 1) & 0xFFFFFFFF})"
                                              if published else "") + f" to {url}; {parser.summary()}")
        if args.wait:
            dl.wait_logged(args.wait_timeout, print_record)
        elif pulses:
            warn_watchdog(dl, pulses, cfg, say)
    finally:
        dl.close()
    return 0


def warn_watchdog(dl: Downloader, pulses: list[int], cfg: Config, say: Say) -> None:
    """A note when plans are due after the watchdog that trips once this command's heartbeat stops."""
    dl.poll()
    enc = dl.status["encoder"]
    reach = cfg.plc.watchdog_s * cfg.belt.speed_mps * cfg.encoder.pulses_per_m
    later = sum(1 for p in pulses if wrap_i32(p - enc) > reach)
    if later:
        say(f"{later} plans are due more than plc.watchdog_s ({cfg.plc.watchdog_s} s) from now: the PLC's "
            "watchdog cancels them once this command's heartbeat stops; use --wait")
