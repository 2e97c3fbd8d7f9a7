"""`flexsort plc status`: read (never write) the PLC's state, for commissioning."""
from __future__ import annotations

import argparse
import json
import time
from typing import Any

from foundation.errors import UsageError
from host.commands.args import config_from_args
from host.commands.plc_common import Session, URLS, action, add_action, plc_url
from host.download import record_json
from host.transport import open_transport
from plc_logic.codec import Codec, wrap_i32
from plc_logic.layout import STATUS, Layout


def add(psub: argparse._SubParsersAction) -> None:
    p = add_action(psub, "status", run, help="read the PLC's state: identity, indices, counters, status, fire log",
                   description="Read (never write) the data block: identity check, plan ring indices, "
                               "status bits, counters, parameter echo, whether the PLC heartbeat and the "
                               "encoder advance (and how fast, against belt.speed_mps), the valve outputs "
                               "and the last fire-log records. For commissioning.",
                   epilog=f"URLs: {URLS}. example: flexsort plc status --plc s7://192.168.0.10?db=100 --records 5")
    p.add_argument("--plc", required=True, metavar="URL", help="the PLC")
    p.add_argument("--records", type=int, default=0, metavar="N", help="also show the last N fire-log records")
    p.add_argument("--json", action="store_true", help="machine-readable JSON")


@action("plc status")
def run(args: argparse.Namespace, session: Session) -> int:
    cfg = config_from_args(args)
    layout = Layout.from_config(cfg)
    codec = Codec(layout)
    url = plc_url(args.plc, cfg, "plc status")
    if args.records < 0:
        raise UsageError("plc status: --records must be >= 0")
    with open_transport(url, cfg.plc.db_number, cfg.plc.timeout_s) as t:
        first, t0 = t.read(0, layout.ring.offset), time.monotonic()
        time.sleep(max(0.05, 5 * cfg.plc.scan_s))
        second, t1 = t.read(0, layout.ring.offset), time.monotonic()
        h = codec.header(second)
        n = min(args.records, layout.fire_log_capacity, h["fire_index"])
        records = [record_json(codec.decode_record(t.read(layout.fire_offset(k), layout.fire_log.stride), 0))
                   for k in range(h["fire_index"] - n, h["fire_index"])]
    h0 = codec.header(first)
    rate = wrap_i32(h["encoder"] - h0["encoder"]) / (t1 - t0)
    doc: dict[str, Any] = {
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
    print("counters: " + ", ".join(f"{k} {h[k]}" for k in ("executed", "late", "overflow", "clamped", "rejected",
                                                            "watchdog_trips", "stale_writes", "fire_index",
                                                            "boot_epoch") if k in h))
    print(f"parameters: max {h['max_duration_us']} us, late tolerance {h['late_tolerance_pulses']} pulses, "
          f"watchdog {h['watchdog_us']} us; valves " + " ".join(f"{v:#010x}" for v in doc["valves"]))
    for r in records:
        print(json.dumps(r))
    return 0
