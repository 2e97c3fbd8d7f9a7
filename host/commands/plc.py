"""`flexsort plc ACTION`: the PLC interface from the host's side, one module per action
(host/commands/plc_*.py), sharing one error path and exit status (plc_common)."""
from __future__ import annotations

import argparse

from host.commands import plc_blow, plc_download, plc_emulate, plc_export, plc_layout, plc_status
from host.commands.plc_common import URLS, note

__all__ = ["register", "URLS", "note"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plc", help="the PLC: data-block layout, PLC sources, download plans, soft PLC",
                       description="The PLC interface: one data-block layout, the SCL/ST sources made from it, "
                                   "plans downloaded into it, and a soft PLC that runs the function block.")
    psub = p.add_subparsers(dest="plc_command", metavar="ACTION", required=True)
    for module in (plc_layout, plc_export, plc_download, plc_status, plc_blow, plc_emulate):
        module.add(psub)
