"""`flexsort plc layout|export|download|emulate`: the PLC interface from the host's side."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Callable

from foundation.errors import UsageError
from host.commands.args import add_config_args, config_from_args
from foundation.config import Config
from host.download import Downloader, DownloadError, PlanLines, record_json
from host.line_feed import LineFeed, open_input
from host.transport import TransportError, UrlError, open_transport, parse_url
from plc_logic.layout import Layout

URLS = ("s7://HOST[:PORT]?rack=0&slot=1&db=N, modbus+tcp://HOST[:PORT]?unit=1&base=0, "
        "modbus+rtu://DEVICE?baud=115200&unit=1&base=0")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plc", help="the PLC: data-block layout, PLC sources, download plans, soft PLC",
                       description="The PLC interface: one data-block layout, the SCL/ST sources made from it, "
                                   "plans downloaded into it, and a soft PLC that runs the function block.")
    psub = p.add_subparsers(dest="plc_command", metavar="ACTION", required=True)

    lay = psub.add_parser("layout", help="print the data-block layout",
                          description="Print the data-block layout: every field's name, byte offset, S7 type and "
                                      "owner (host/plc), the plan ring and the fire log.",
                          epilog="example: flexsort plc layout --json > layout.json")
    add_config_args(lay)
    lay.add_argument("--json", action="store_true", help="machine-readable JSON (default: a table)")
    lay.set_defaults(func=_layout)

    exp = psub.add_parser("export", help="write the PLC sources (SCL for S7, ST for CODESYS/TwinCAT)",
                          description="Write the PLC sources made from the layout of this configuration: "
                                      "flexsort.scl (TIA Portal external source) and/or flexsort.st (IEC 61131-3).",
                          epilog="example: flexsort plc export --lang scl --out plc_src/")
    add_config_args(exp)
    exp.add_argument("--lang", choices=("scl", "st", "openplc", "all"), default="all",
                     help="which source (default: all = scl and st; openplc: a whole OpenPLC v3 program)")
    exp.add_argument("--out", required=True, metavar="DIR", help="output folder (created when missing)")
    exp.set_defaults(func=_export)

    dl = psub.add_parser("download", help="download plans (flexsort plan lines) into the PLC",
                         description="Read plan lines (the output of `flexsort plan`), check the PLC's identity, "
                                     "write the entries into the plan ring and publish them. Coal and error "
                                     "lines are skipped with a note on stderr. Exits 0 once everything is "
                                     "published; the PLC's watchdog closes the valves when this command's "
                                     "heartbeat stops, so use --wait for plans due later than plc.watchdog_s.",
                         epilog=f"URLs: {URLS}. example: flexsort plan dets.jsonl | "
                                "flexsort plc download --plc s7://192.168.0.10?db=100 --wait -")
    add_config_args(dl)
    dl.add_argument("--plc", required=True, metavar="URL", help="the PLC")
    dl.add_argument("input", nargs="?", default="-", metavar="FILE|-", help="plan lines (default: stdin)")
    dl.add_argument("--wait", action="store_true",
                    help="keep the heartbeat, wait for the fire log and print each entry's outcome (JSON lines)")
    dl.add_argument("--wait-timeout", type=float, default=60.0, metavar="S",
                    help="with --wait: give up after S seconds (default 60)")
    dl.set_defaults(func=_download)

    stt = psub.add_parser("status", help="read the PLC's state: identity, indices, counters, status, fire log",
                          description="Read (never write) the data block: identity check, plan ring indices, "
                                      "status bits, counters, parameter echo, whether the PLC heartbeat and the "
                                      "encoder advance (and how fast, against belt.speed_mps), the valve outputs "
                                      "and the last fire-log records. For commissioning.",
                          epilog=f"URLs: {URLS}. example: flexsort plc status --plc s7://192.168.0.10?db=100 --records 5")
    add_config_args(stt)
    stt.add_argument("--plc", required=True, metavar="URL", help="the PLC")
    stt.add_argument("--records", type=int, default=0, metavar="N", help="also show the last N fire-log records")
    stt.add_argument("--json", action="store_true", help="machine-readable JSON")
    stt.set_defaults(func=_status)

    bl = psub.add_parser("blow", help="one test blow on a lane, for commissioning the valves",
                         description="Publish one entry that opens PORTS of LANE --after seconds of belt travel "
                                     "from now, for --duration seconds, wait for its fire-log record (heartbeat "
                                     "going) and print it as a JSON line. Exit 0 when it fired.",
                         epilog=f"URLs: {URLS}. example: flexsort plc blow --plc s7://192.168.0.10?db=100 "
                                "--lane 2 --ports 0x00F --duration 0.05")
    add_config_args(bl)
    bl.add_argument("--plc", required=True, metavar="URL", help="the PLC")
    bl.add_argument("--lane", type=int, required=True, help="lane 0..belt.lanes-1")
    bl.add_argument("--ports", type=_mask, required=True, metavar="MASK",
                    help="port bit mask (bit j = port j of the lane's grid), e.g. 0x3F")
    bl.add_argument("--duration", type=float, default=0.05, metavar="S", help="blow time (s, default 0.05)")
    bl.add_argument("--after", type=float, default=0.2, metavar="S",
                    help="belt travel time from now to the blow (s, default 0.2)")
    bl.set_defaults(func=_blow)

    em = psub.add_parser("emulate", help="run a soft PLC: protocol server + function block + encoder",
                         description="A soft PLC: a protocol server holds the data block, the reference function "
                                     "block scans it every plc.scan_s, the encoder advances at belt.speed_mps. "
                                     "Prints `listening on URL` on stderr, then each fire-log record as a JSON "
                                     "line on stdout. Port 0 picks a free port.",
                         epilog=f"URLs: {URLS}. example: flexsort plc emulate --listen s7://127.0.0.1:1102?db=100")
    add_config_args(em)
    em.add_argument("--listen", required=True, metavar="URL", help="where to serve the data block")
    em.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    em.add_argument("--encoder-start", type=int, default=0, metavar="N", help="encoder count at start (default 0)")
    em.add_argument("--valves", action="store_true", help="also print every valve change as a JSON line")
    em.set_defaults(func=_emulate)


def _mask(text: str) -> int:
    """A port mask: decimal, 0x hex or 0b binary."""
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port mask (e.g. 0x3F, 0b1001 or 9)") from None


def note(command: str) -> Callable[[str], None]:
    def emit(msg: str) -> None:
        print(f"flexsort: {command}: {msg}", file=sys.stderr, flush=True)

    return emit


def _url(text: str, cfg: Config):
    try:
        return parse_url(text, cfg.plc.db_number)
    except UrlError as e:
        raise UsageError(f"plc: {e}") from None


# --- layout / export --------------------------------------------------------------------------
def _layout(args: argparse.Namespace) -> int:
    layout = Layout.from_config(config_from_args(args))
    doc = layout.to_json()
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(f"flexsort data block: {doc['size']} bytes, big-endian, S7 standard access, "
          f"layout version {doc['version']}, hash 16#{doc['layout_hash']:08X}")
    print(f"{'offset':>6}  {'type':<6} {'owner':<5} name")
    for f in doc["fields"]:
        value = "" if "value" not in f else f"  = {f['value']:#x}" if f["type"] == "DWORD" else f"  = {f['value']}"
        print(f"{f['offset']:>6}  {f['type']:<6} {f['owner']:<5} {f['name']}{value}")
    v = doc["valves"]
    print(f"{v['offset']:>6}  DWORD  plc   valves[0..{v['count'] - 1}]")
    for name in ("plan_ring", "fire_log", "pending_table"):
        r = doc[name]
        fields = ", ".join(f"{f['name']}@{f['offset']}:{f['type']}" for f in r["fields"])
        print(f"{r['offset']:>6}  {r['owner']:<12} {name}[0..{r['capacity'] - 1}], stride {r['stride']}: {fields}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from plc_logic.function_block import FBParams
    from plc_logic.generate import write

    cfg = config_from_args(args)
    langs = ("scl", "st") if args.lang == "all" else (args.lang,)
    try:
        paths = write(Path(args.out), Layout.from_config(cfg), FBParams.from_config(cfg), langs)
    except OSError as e:
        raise UsageError(f"plc export: cannot write to {args.out}: {e.strerror or e}") from None
    for path in paths:
        print(path)
    return 0


# --- download ---------------------------------------------------------------------------------
def _download(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    url = _url(args.plc, cfg)
    say = note("plc download")
    stream = open_input(args.input, "plc download")
    parser = PlanLines(layout.lanes, say)
    out = sys.stdout
    dl = Downloader(open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s), layout, cfg, note=say)

    def emit(rec, ident) -> None:
        out.write(json.dumps(record_json(rec, ident)) + "\n")
        out.flush()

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
                    emit(rec, ident)
        say(f"published {published} plans" + (f" (seq {first}..{dl.write_index - 1})" if published else "")
            + f" to {url}; {parser.summary()}")
        if args.wait:
            dl.wait_logged(args.wait_timeout, emit)
        elif pulses:
            _warn_watchdog(dl, pulses, cfg, say)
    except (DownloadError, TransportError) as e:
        say(str(e))
        return 1
    finally:
        dl.close()
    return 0


def _warn_watchdog(dl: Downloader, pulses: list[int], cfg: Config, say: Callable[[str], None]) -> None:
    """A note when plans are due after the watchdog that trips once this command's heartbeat stops."""
    from plc_logic.codec import wrap_i32

    dl.poll()
    enc = dl.status["encoder"]
    reach = cfg.plc.watchdog_s * cfg.belt.speed_mps * cfg.encoder.pulses_per_m
    later = sum(1 for p in pulses if wrap_i32(p - enc) > reach)
    if later:
        say(f"{later} plans are due more than plc.watchdog_s ({cfg.plc.watchdog_s} s) from now: the PLC's "
            "watchdog skips them once this command's heartbeat stops; use --wait")


# --- blow -------------------------------------------------------------------------------------
def _blow(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    url = _url(args.plc, cfg)
    if not 0 <= args.lane < layout.lanes:
        raise UsageError(f"plc blow: --lane {args.lane} is outside 0..{layout.lanes - 1}")
    if not 0 < args.ports <= 0xFFFFFFFF:
        raise UsageError(f"plc blow: --ports {args.ports:#x} must be a non-zero 32-bit mask")
    if not 0 < args.duration <= cfg.plc.max_duration_s:
        raise UsageError(f"plc blow: --duration must be within (0, plc.max_duration_s = {cfg.plc.max_duration_s}]")
    if not 0 < args.after < 60:
        raise UsageError("plc blow: --after must be within (0, 60) s")
    say = note("plc blow")
    dl = Downloader(open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s), layout, cfg, note=say)
    got = []
    try:
        dl.connect()
        dl.tick()  # a first heartbeat re-arms a tripped watchdog before the blow is due
        enc = dl.codec.get(dl.transport.read(0, dl.codec.header_size), "encoder")
        lead = round(args.after * cfg.belt.speed_mps * cfg.encoder.pulses_per_m)
        dl.run_batch([(args.lane, enc + lead, args.ports, round(args.duration * 1e6), "test-blow")])
        dl.wait_logged(args.after + args.duration + 5.0, lambda rec, ident: got.append(record_json(rec, ident)))
    except (DownloadError, TransportError) as e:
        say(str(e))
        return 1
    finally:
        dl.close()
    print(json.dumps(got[0]))
    return 0 if got[0]["outcome"] == "fired" else 1


# --- status -----------------------------------------------------------------------------------
def _status(args: argparse.Namespace) -> int:
    import time

    from plc_logic.codec import Codec
    from plc_logic.layout import STATUS

    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    codec = Codec(layout)
    url = _url(args.plc, cfg)
    if args.records < 0:
        raise UsageError("plc status: --records must be >= 0")
    say = note("plc status")
    try:
        with open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s) as t:
            first, t0 = t.read(0, layout.ring.offset), time.monotonic()
            time.sleep(max(0.05, 5 * cfg.plc.scan_s))
            second, t1 = t.read(0, layout.ring.offset), time.monotonic()
            h = codec.header(second)
            n = min(args.records, layout.fire_log_capacity, h["fire_index"])
            records = [record_json(codec.decode_record(t.read(layout.fire_offset(k), layout.fire_log.stride), 0))
                       for k in range(h["fire_index"] - n, h["fire_index"])]
    except TransportError as e:
        say(str(e))
        return 1
    from plc_logic.codec import wrap_i32

    h0 = codec.header(first)
    rate = wrap_i32(h["encoder"] - h0["encoder"]) / (t1 - t0)
    doc = {
        "url": str(url),
        "identity": codec.identity_problems(second) or "ok",
        "status": [name for name, (bit, _) in STATUS.items() if h["status"] & bit],
        "plc_scanning": h["plc_heartbeat"] != h0["plc_heartbeat"],
        "encoder_pulses_per_s": round(rate, 1),
        "expected_pulses_per_s": round(cfg.belt.speed_mps * cfg.encoder.pulses_per_m, 1),
        "ring_used": (h["write_index"] - h["read_index"]) & 0xFFFFFFFF,
        "header": h,
        "valves": codec.valves(second),
        "records": records,
    }
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(f"{doc['url']}: identity {doc['identity'] if doc['identity'] == 'ok' else '; '.join(doc['identity'])}")
    print(f"PLC {'scanning' if doc['plc_scanning'] else 'NOT scanning (plc_heartbeat unchanged)'}; "
          f"status: {', '.join(doc['status']) or '-'}")
    print(f"encoder {h['encoder']}, {doc['encoder_pulses_per_s']} pulses/s "
          f"(belt.speed_mps x encoder.pulses_per_m = {doc['expected_pulses_per_s']})")
    print(f"ring: write_index {h['write_index']}, read_index {h['read_index']}, "
          f"{doc['ring_used']}/{layout.ring_capacity} used; pending {h['pending']}, blowing {h['active']}")
    print("counters: " + ", ".join(f"{k} {h[k]}" for k in ("executed", "late", "overflow", "clamped",
                                                            "rejected", "watchdog_trips", "fire_index")))
    print(f"parameters: max {h['max_duration_us']} us, late tolerance {h['late_tolerance_pulses']} pulses, "
          f"watchdog {h['watchdog_us']} us; valves " + " ".join(f"{v:#010x}" for v in doc["valves"]))
    for r in records:
        print(json.dumps(r))
    return 0


# --- emulate ----------------------------------------------------------------------------------
def _emulate(args: argparse.Namespace) -> int:
    from plc_logic.soft_plc import SoftPlc

    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    url = _url(args.listen, cfg)
    say = note("plc emulate")
    out = sys.stdout
    lock = threading.Lock()

    def line(obj: dict[str, Any]) -> None:
        with lock:
            out.write(json.dumps(obj) + "\n")
            out.flush()

    def on_record(t: float, rec) -> None:
        obj = {"t_s": round(t, 6)}
        obj.update({k: v for k, v in record_json(rec).items() if k != "id"})
        line(obj)

    def on_valves(t: float, ev) -> None:
        line({"t_s": round(t, 6), "event": "valves", "lane": ev.lane, "on": ev.on, "off": ev.off, "mask": ev.mask})

    plc = SoftPlc(layout, cfg, url, encoder_start=args.encoder_start, on_record=on_record,
                  on_valves=on_valves if args.valves else None, note=say)
    try:
        bound = plc.start()
    except (OSError, RuntimeError, ValueError) as e:
        hint = " (ports below 1024 need privileges: try :1102 or :0)" if url.port and url.port < 1024 else ""
        say(f"cannot listen on {url}: {e}{hint}")
        return 1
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
