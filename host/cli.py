"""`flexsort` command line: one subcommand module each under host/commands (and hil.cli)."""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from foundation.errors import ConfigError, UsageError
from host.config import Config, load_config

# Subcommand modules, in --help order; each has register(subparsers).
COMMAND_MODULES = [
    "host.commands.plan",
    "host.commands.config_cmd",
    "host.commands.calibrate",
    "host.commands.angle",
    "host.commands.fuse",
    "host.commands.plc",
    "host.commands.serve",
    "hil.cli",
]


def add_config_args(p: argparse.ArgumentParser) -> None:
    """`--config FILE` and repeated `--set section.key=value`."""
    p.add_argument("--config", metavar="FILE", help="line configuration TOML (default: config/line.toml)")
    p.add_argument("--set", dest="overrides", metavar="SECTION.KEY=VALUE", action="append", default=[],
                   help="override one config key, typed by the key (repeatable)")


def config_from_args(args: argparse.Namespace, path: str | None = None) -> Config:
    """The effective configuration of a command's --config/--set (or of `path`)."""
    return load_config(path if path is not None else args.config, args.overrides)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flexsort",
        description="Flexible pneumatic coal/gangue sorting: plan blows, drive the PLC, simulate the line.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue  # not written yet
            raise
        module.register(sub)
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
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
