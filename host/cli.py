"""`flexsort` command line: one subcommand module each under host/commands; the other parts' commands
(hil's) join through the `flexsort.commands` entry points."""
from __future__ import annotations

import argparse
import importlib
import sys
from importlib.metadata import entry_points
from typing import Sequence

from foundation.errors import ConfigError, Failure, UsageError

# Subcommand modules, in --help order; each has register(subparsers).
COMMAND_MODULES = [
    "host.commands.plan",
    "host.commands.config_cmd",
    "host.commands.calibrate",
    "host.commands.angle",
    "host.commands.fuse",
    "host.commands.plc",
    "host.commands.serve",
]
COMMAND_ENTRY_POINTS = "flexsort.commands"  # other parts' subcommand modules (hil's), after host's


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flexsort",
        description="Flexible pneumatic coal/gangue sorting: plan blows, drive the PLC, simulate the line.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    plugins = sorted(entry_points(group=COMMAND_ENTRY_POINTS), key=lambda e: e.name)
    for name in COMMAND_MODULES + [ep.value for ep in plugins]:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"flexsort: config: {e}", file=sys.stderr)
        return 2
    except UsageError as e:
        print(f"flexsort: {e}", file=sys.stderr)
        return 2
    except Failure as e:
        print(f"flexsort: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
