"""`flexsort config show [--json]` and `flexsort config keys`."""
from __future__ import annotations

import argparse

from host.commands.args import add_config_args, config_from_args
from foundation.config import keys_markdown


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="show the effective configuration or the key reference",
                       description="Show the effective configuration (file + --set overrides) or list every key.")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = csub.add_parser("show", help="print the effective configuration",
                           description="Print the effective configuration: TOML-like text, or JSON with --json.")
    add_config_args(show)
    show.add_argument("--json", action="store_true", help="print JSON instead of TOML-like text")
    show.set_defaults(func=_show)
    keys = csub.add_parser("keys", help="print every config key as a Markdown table",
                           description="Print every config key (type, default, meaning) as a Markdown table.")
    keys.set_defaults(func=lambda a: print(keys_markdown()))


def _show(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.json:
        print(cfg.to_json())
        return 0
    for section, values in cfg.as_dict().items():
        print(f"[{section}]")
        for k, v in values.items():
            print(f"{k} = {_toml_value(v)}" if v is not None else f"# {k} = (unset)")
        print()
    return 0


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):  # an array (of inline tables): model.compensation
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)
