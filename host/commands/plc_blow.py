"""`flexsort plc blow`: one test blow on a lane, for commissioning the valves."""
from __future__ import annotations

import argparse
import json
from typing import Any

from foundation.errors import UsageError
from host.commands.args import config_from_args
from host.commands.plc_common import Session, URLS, action, add_action, plc_url
from host.download import Downloader, record_json
from host.transport import open_transport
from plc_logic.codec import FireRecord
from plc_logic.layout import Layout


def add(psub: argparse._SubParsersAction) -> None:
    p = add_action(psub, "blow", run, help="one test blow on a lane, for commissioning the valves",
                   description="Publish one entry that opens PORTS of LANE --after seconds of belt travel "
                               "from now, for --duration seconds, wait for its fire-log record (heartbeat "
                               "going) and print it as a JSON line. Exit 0 when it fired, else 1.",
                   epilog=f"URLs: {URLS}. example: flexsort plc blow --plc s7://192.168.0.10?db=100 "
                          "--lane 2 --ports 0x00F --duration 0.05")
    p.add_argument("--plc", required=True, metavar="URL", help="the PLC")
    p.add_argument("--lane", type=int, required=True, help="lane 0..belt.lanes-1")
    p.add_argument("--ports", type=_mask, required=True, metavar="MASK",
                   help="port bit mask (bit j = port j of the lane's grid), e.g. 0x3F")
    p.add_argument("--duration", type=float, default=0.05, metavar="S", help="blow time (s, default 0.05)")
    p.add_argument("--after", type=float, default=0.2, metavar="S",
                   help="belt travel time from now to the blow (s, default 0.2)")


def _mask(text: str) -> int:
    """A port mask: decimal, 0x hex or 0b binary."""
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port mask (e.g. 0x3F, 0b1001 or 9)") from None


@action("plc blow")
def run(args: argparse.Namespace, session: Session) -> int:
    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    url = plc_url(args.plc, cfg, "plc blow")
    if not 0 <= args.lane < layout.lanes:
        raise UsageError(f"plc blow: --lane {args.lane} is outside 0..{layout.lanes - 1}")
    if not 0 < args.ports <= 0xFFFFFFFF:
        raise UsageError(f"plc blow: --ports {args.ports:#x} must be a non-zero 32-bit mask")
    if not 0 < args.duration <= cfg.plc.max_duration_s:
        raise UsageError(f"plc blow: --duration must be within (0, plc.max_duration_s = {cfg.plc.max_duration_s}]")
    if not 0 < args.after < 60:
        raise UsageError("plc blow: --after must be within (0, 60) s")
    dl = session.downloader(Downloader(open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s), layout, cfg,
                                       note=session.say), every_plan_logged=True)
    got: list[dict[str, Any]] = []

    def keep(rec: FireRecord, ident: Any) -> None:
        got.append(record_json(rec, ident))

    try:
        dl.connect()
        dl.tick()  # a first heartbeat re-arms a tripped watchdog before the blow is due
        dl.poll()
        lead = round(args.after * cfg.belt.speed_mps * cfg.encoder.pulses_per_m)
        dl.run_batch([(args.lane, dl.status["encoder"] + lead, args.ports, round(args.duration * 1e6), "test-blow")])
        dl.wait_logged(args.after + args.duration + 5.0, keep)
    finally:
        dl.close()
    for obj in got:
        print(json.dumps(obj))
    return 0
