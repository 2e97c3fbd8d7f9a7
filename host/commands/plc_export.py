"""`flexsort plc export`: the PLC sources (SCL, ST) made from the layout of this configuration."""
from __future__ import annotations

import argparse
from pathlib import Path

from foundation.errors import UsageError
from host.commands.args import config_from_args
from host.commands.plc_common import add_action
from plc_logic.layout import Layout


def add(psub: argparse._SubParsersAction) -> None:
    p = add_action(psub, "export", run, help="write the PLC sources (SCL for S7, ST for CODESYS/TwinCAT)",
                   description="Write the PLC sources made from the layout of this configuration: "
                               "flexsort.scl (TIA Portal external source) and/or flexsort.st (IEC 61131-3).",
                   epilog="example: flexsort plc export --lang scl --out plc_src/")
    p.add_argument("--lang", choices=("scl", "st", "openplc", "all"), default="all",
                   help="which source (default: all = scl and st; openplc: a whole OpenPLC v3 program)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created when missing)")


def run(args: argparse.Namespace) -> int:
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
