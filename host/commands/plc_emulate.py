"""`flexsort plc emulate`: a soft PLC (protocol server, reference function block, encoder)."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

from host.commands.args import config_from_args
from host.commands.plc_common import CommandFailed, Session, URLS, action, add_action, plc_url
from host.download import record_json
from plc_logic.codec import FireRecord
from plc_logic.function_block import ValveEvent
from plc_logic.layout import Layout
from plc_logic.soft_plc import SoftPlc


def add(psub: argparse._SubParsersAction) -> None:
    p = add_action(psub, "emulate", run, help="run a soft PLC: protocol server + function block + encoder",
                   description="A soft PLC: a protocol server holds the data block, the reference function "
                               "block scans it every plc.scan_s, the encoder advances at belt.speed_mps. "
                               "Prints `listening on URL` on stderr, then each fire-log record as a JSON "
                               "line on stdout. Port 0 picks a free port.",
                   epilog=f"URLs: {URLS}. example: flexsort plc emulate --listen s7://127.0.0.1:1102?db=100")
    p.add_argument("--listen", required=True, metavar="URL", help="where to serve the data block")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--encoder-start", type=int, default=0, metavar="N", help="encoder count at start (default 0)")
    p.add_argument("--valves", action="store_true", help="also print every valve change as a JSON line")


@action("plc emulate")
def run(args: argparse.Namespace, session: Session) -> int:
    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    url = plc_url(args.listen, cfg, "plc emulate")
    say = session.say
    out = sys.stdout
    lock = threading.Lock()

    def line(obj: dict[str, Any]) -> None:
        with lock:
            out.write(json.dumps(obj) + "\n")
            out.flush()

    def on_record(t: float, rec: FireRecord) -> None:
        obj: dict[str, Any] = {"t_s": round(t, 6)}
        obj.update({k: v for k, v in record_json(rec).items() if k != "id"})
        line(obj)

    def on_valves(t: float, ev: ValveEvent) -> None:
        line({"t_s": round(t, 6), "event": "valves", "lane": ev.lane, "on": ev.on, "off": ev.off, "mask": ev.mask})

    plc = SoftPlc(layout, cfg, url, encoder_start=args.encoder_start, on_record=on_record,
                  on_valves=on_valves if args.valves else None, note=say)
    try:
        bound = plc.start()
    except (OSError, RuntimeError, ValueError) as e:
        hint = " (ports below 1024 need privileges: try :1102 or :0)" if url.port and url.port < 1024 else ""
        raise CommandFailed(f"cannot listen on {url}: {e}{hint}") from None
    say(f"listening on {bound}")
    previous = signal.signal(signal.SIGTERM, lambda *a: plc.request_stop()) \
        if threading.current_thread() is threading.main_thread() else None
    try:
        plc.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        plc.stop()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    say(f"stopped after {plc.scans} scans ({plc.overruns} overruns, {plc.refused} refused writes)")
    return 0
