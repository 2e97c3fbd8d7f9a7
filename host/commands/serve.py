"""`flexsort serve --plc URL`: the host service. Fused detections (JSON lines) on stdin or TCP
connections — or the two camera streams, NIR lines and depth frames, fused here by
host.fusion's Fuser — → plans (host.planner) → downloaded into the PLC; the fire log read back
and written to stdout as JSON lines."""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any, Callable

from foundation.errors import UsageError
from host.commands.args import add_config_args, config_from_args
from host.commands.plc_common import URLS, CommandFailed, Session, action, plc_url
from host.commands.plc_download import print_lost
from foundation.config import Config
from host.download import Downloader, PlanLines, record_json
from host.fusion.frame_io import CameraFeed, add_camera_args
from host.line_feed import LineFeed, listen_address, stop_on_signals
from host.plan_stream import LinePlanner
from host.planner import Planner
from host.transport import open_transport
from plc_logic.layout import Layout


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve", help="the host service: detections (or the two camera streams) in, plans into the PLC, fire log out",
        description="The host service: plan every gangue, download the plans into the PLC, keep its watchdog fed\n"
                    "and write every fire-log record as a JSON line on stdout ({id, seq, lane, outcome, flags,\n"
                    "port_mask, fire_pulse, on_pulse, off_pulse, duration_us}). The input is either\n"
                    "  fused detections (JSON lines, as for `flexsort plan`) on stdin or from TCP connections\n"
                    "  (--listen), or\n"
                    "  the two camera streams, NIR detections (--nir) and depth frames (--frames), as\n"
                    "  `flexsort fuse` takes them, fused here (the cameras' encoder counts must be the PLC's).\n"
                    "Notes, bad lines and bad frames go to stderr, one line each, and the stream goes on. Ends\n"
                    "when the input ends and the last plan is logged (at most --drain s); with --listen or a\n"
                    "tcp:// input on SIGINT/SIGTERM.",
        epilog=f"URLs: {URLS}.\n"
               "examples:\n"
               "  flexsort fuse --nir nir.jsonl --frames frames/ | flexsort serve --plc 's7://192.168.0.10?db=100'\n"
               "  flexsort serve --plc 's7://192.168.0.10?db=100' --listen 0.0.0.0:5600\n"
               "  flexsort serve --plc 's7://192.168.0.10?db=100' --nir tcp://0.0.0.0:5601 --frames tcp://0.0.0.0:5602\n"
               "  nir-driver | flexsort serve --plc 's7://192.168.0.10?db=100' --nir - --frames tcp://0.0.0.0:5602\n"
               "A frame stream: per frame one JSON line {\"encoder\": N} and then one .npy array\n"
               "(host.fusion.frame_io.write_record); a folder: *.npy / 16-bit *.png frames with index.csv\n"
               "(file,encoder) or 'enc<COUNT>' in the file names.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_args(p)
    p.add_argument("--plc", required=True, metavar="URL", help="the PLC")
    p.add_argument("--listen", metavar="HOST:PORT",
                   help="take fused detections from TCP connections on HOST:PORT (port 0: a free one, named on "
                        "stderr) instead of stdin")
    add_camera_args(p, required=False)
    p.add_argument("--drain", type=float, default=10.0, metavar="S",
                   help="at the end, wait up to S seconds for the fire log of published plans (default 10)")
    p.set_defaults(func=run)


class _Host:
    """Plans, the download and the fire log of one serve run (one thread owns it)."""

    def __init__(self, cfg: Config, dl: Downloader, say: Callable[[str], None]) -> None:
        self.dl, self.poll_s = dl, cfg.plc.poll_s
        self.planner = LinePlanner(Planner(cfg))
        self.plan_lines = PlanLines(dl.layout.lanes, say, numbered=False)
        self.planned = 0
        self.on_encoder: Callable[[int], None] | None = None  # the PLC's encoder count, each poll
        self._polled = 0.0

    def download(self, lines: list) -> None:
        """Detection lines → plans → published."""
        plans = self.plan_lines.parse(self.planner.plan_lines(lines))
        if plans:
            self.dl.run_batch(plans)
            self.planned += len(plans)

    def download_records(self, records: list[dict]) -> None:
        if records:
            self.download([json.dumps(r) for r in records])

    def emit(self, rec: Any, ident: Any) -> None:
        sys.stdout.write(json.dumps(record_json(rec, ident)) + "\n")
        sys.stdout.flush()

    def service(self) -> None:
        """Heartbeat when due; every plc.poll_s the fire log (and the encoder) read back."""
        self.dl.tick()
        now = time.monotonic()
        if now - self._polled >= self.poll_s:
            self._polled = now
            for rec, ident in self.dl.poll():
                self.emit(rec, ident)
            if self.on_encoder is not None and "encoder" in self.dl.status:
                self.on_encoder(self.dl.status["encoder"])


@action("serve")
def run(args: argparse.Namespace, session: Session) -> int:
    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    url = plc_url(args.plc, cfg, "serve")
    cameras = args.nir is not None or args.frames is not None
    if cameras and (args.nir is None or args.frames is None):
        raise UsageError("serve: --nir and --frames go together (the two camera streams); "
                         "without both, serve reads fused detections")
    if cameras and args.listen:
        raise UsageError("serve: --listen takes fused detections; with --nir and --frames give each camera's "
                         "tcp://HOST:PORT there")
    listen = listen_address(args.listen, f"serve: --listen {args.listen!r}") if args.listen else None
    say = session.say
    cams = fuser = None
    if cameras:
        from host.fusion.fuser import Fuser

        fuser = Fuser(cfg, on_error=say)
        cams = CameraFeed(fuser, say)
        for line in cams.open(args.nir, args.frames, "serve"):
            say(line)
    feed = cams.feed if cams is not None else LineFeed()
    dl = session.downloader(Downloader(open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s), layout, cfg,
                                       note=say, on_lost=print_lost), every_plan_logged=True)
    host = _Host(cfg, dl, say)
    period = min(cfg.plc.poll_s, cfg.plc.heartbeat_s)
    try:
        with stop_on_signals(feed.close):
            dl.connect()
            if cams is not None and fuser is not None:
                say(f"connected to {url}")
                fz = fuser
                host.on_encoder = lambda enc: host.download_records(fz.tick(enc))
                for records in cams.fused(host.service, period, args.sync_wait):
                    host.download_records(records)
                    host.service()
                host.on_encoder = None
                host.download_records(fuser.flush())
            else:
                assert isinstance(feed, LineFeed)
                if listen:
                    try:
                        bound = feed.listen(*listen)
                    except OSError as e:
                        raise CommandFailed(f"cannot listen on {args.listen}: {e.strerror or e}") from None
                    say(f"listening for detections on {bound[0]}:{bound[1]}")
                else:
                    feed.add_stream(sys.stdin.buffer)
                say(f"connected to {url}")
                for batch in feed.batches(host.service, period):
                    host.download(batch)
                    host.service()
            if dl.unresolved():
                dl.wait_logged(args.drain, host.emit)
        say(f"published {host.planned} plans; {host.plan_lines.summary()}")
        if fuser is not None:
            say("fusion: " + json.dumps(fuser.stats.as_dict()))
    finally:
        feed.close()
        dl.close()
    return 0
