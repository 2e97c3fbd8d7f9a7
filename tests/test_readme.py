"""README documents every config key and every command."""
import importlib.util
import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _render():
    spec = importlib.util.spec_from_file_location("update_readme_keys", ROOT / "scripts/update_readme_keys.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.render


def test_readme_key_table_is_current():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert _render()(text) == text, "README key table is stale: run `make readme`"


def test_readme_names_every_command():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    commands = sorted(_subcommands())
    assert "plan" in commands
    for c in commands:
        assert f"flexsort {c}" in text, f"README does not document `flexsort {c}`"


def _subcommands() -> list[str]:
    from host.cli import build_parser

    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return list(action.choices)
