"""Options every command that reads the line configuration shares."""
from __future__ import annotations

import argparse

from foundation.config import Config, load_config


def add_config_args(p: argparse.ArgumentParser) -> None:
    """`--config FILE` and repeated `--set section.key=value`."""
    p.add_argument("--config", metavar="FILE", help="line configuration TOML (default: config/line.toml)")
    p.add_argument("--set", dest="overrides", metavar="SECTION.KEY=VALUE", action="append", default=[],
                   help="override one config key, typed by the key (repeatable)")


def config_from_args(args: argparse.Namespace, path: str | None = None) -> Config:
    """The effective configuration of a command's --config/--set (or of `path`)."""
    return load_config(path if path is not None else args.config, args.overrides)
