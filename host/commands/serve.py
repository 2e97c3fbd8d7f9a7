"""`flexsort serve --plc URL`: the host service. Detections (JSON lines) on stdin or TCP
connections → plans (host.planner) → downloaded into the PLC; the fire log read back and
written to stdout as JSON lines."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from host.cli import UsageError, add_config_args, config_from_args
from host.commands.plc import URLS, note
from host.download import Downloader, DownloadError, PlanLines, record_json
from host.line_feed import LineFeed
from host.plan_stream import LinePlanner
from host.planner import Planner
from host.transport import TransportError, UrlError, open_transport, parse_url
from plc_logic.layout import Layout


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="the host service: detections in, plans into the PLC, fire log out",
                       description="Read fused detections (JSON lines, as for `flexsort plan`) from stdin or "
                                   "from TCP connections, plan every gangue, download the plans into the PLC and "
                                   "write every fire-log record as a JSON line on stdout ({id, seq, lane, outcome, "
                                   "flags, port_mask, fire_pulse, on_pulse, off_pulse, duration_us}). Notes on "
                                   "stderr. Keeps the PLC's watchdog fed. With stdin it ends when the input ends "
                                   "and the last plan is logged; with --listen on SIGINT/SIGTERM.",
                       epilog=f"URLs: {URLS}. example: fuse ... | flexsort serve --plc s7://192.168.0.10?db=100")
    add_config_args(p)
    p.add_argument("--plc", required=True, metavar="URL", help="the PLC")
    p.add_argument("--listen", metavar="HOST:PORT",
                   help="take detections from TCP connections on HOST:PORT (port 0: a free one) instead of stdin")
    p.add_argument("--drain", type=float, default=10.0, metavar="S",
                   help="at the end, wait up to S seconds for the fire log of published plans (default 10)")
    p.set_defaults(func=run)


def _listen_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or int(port) > 65535:
        raise UsageError(f"serve: --listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:5555")
    return host or "127.0.0.1", int(port)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    try:
        url = parse_url(args.plc, cfg.plc.db_number)
    except UrlError as e:
        raise UsageError(f"serve: {e}") from None
    say = note("serve")
    listen = _listen_address(args.listen) if args.listen else None
    planner = LinePlanner(Planner(cfg))
    plan_lines = PlanLines(layout.lanes, say, numbered=False)
    dl = Downloader(open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s), layout, cfg, note=say)
    feed = LineFeed()
    out = sys.stdout

    def emit(rec, ident) -> None:
        out.write(json.dumps(record_json(rec, ident)) + "\n")
        out.flush()

    last_poll = [0.0]

    def service() -> None:
        dl.tick()
        now = time.monotonic()
        if now - last_poll[0] >= cfg.plc.poll_s:
            last_poll[0] = now
            for rec, ident in dl.poll():
                emit(rec, ident)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *a: feed.close())
    planned = 0
    try:
        dl.connect()
        if listen:
            host, port = feed.listen(*listen)
            say(f"listening for detections on {host}:{port}")
        else:
            feed.add_stream(sys.stdin.buffer)
        say(f"connected to {url}")
        try:
            for batch in feed.batches(service, min(cfg.plc.poll_s, cfg.plc.heartbeat_s)):
                plans = plan_lines.parse(planner.plan_lines(batch))
                if plans:
                    dl.run_batch(plans)
                    planned += len(plans)
                service()
        except KeyboardInterrupt:
            feed.close()
        if dl.inflight:
            dl.wait_logged(args.drain, emit)
        say(f"published {planned} plans; {plan_lines.summary()}")
    except (DownloadError, TransportError) as e:
        say(str(e))
        return 1
    except OSError as e:
        say(f"cannot listen on {args.listen}: {e.strerror or e}")
        return 1
    finally:
        feed.close()
        dl.close()
    return 0

