"""`flexsort plc layout`: the data-block layout, as a table or JSON."""
from __future__ import annotations

import argparse
import json

from host.commands.args import config_from_args
from host.commands.plc_common import add_action
from plc_logic.layout import Layout


def add(psub: argparse._SubParsersAction) -> None:
    p = add_action(psub, "layout", run, help="print the data-block layout",
                   description="Print the data-block layout: every field's name, byte offset, S7 type and "
                               "owner (host/plc), the plan ring and the fire log.",
                   epilog="example: flexsort plc layout --json > layout.json")
    p.add_argument("--json", action="store_true", help="machine-readable JSON (default: a table)")


def run(args: argparse.Namespace) -> int:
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
