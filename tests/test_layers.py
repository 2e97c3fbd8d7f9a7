"""The import arrows of the README's part table: down the table only, no circle (read with ast)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("foundation", "plc_logic", "host", "hil")  # each may import only those before it
MAY_IMPORT = {part: set(PARTS[: i + 1]) for i, part in enumerate(PARTS)}


def _modules() -> dict[str, Path]:
    out = {}
    for part in PARTS:
        for path in (ROOT / part).rglob("*.py"):
            if "generated" in path.parts:
                continue
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = path
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(sub) for sub in ast.walk(node))
    return skip


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules `name` imports at run time (imports under TYPE_CHECKING are for mypy only)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_nodes(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            targets += [base] + [f"{base}.{a.name}" for a in node.names]
    out = set()
    for t in targets:
        parts = t.split(".")
        hit = next((".".join(parts[:k]) for k in range(len(parts), 0, -1) if ".".join(parts[:k]) in known), None)
        if hit and hit != name:
            out.add(hit)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {name: _imports(name, path, set(mods)) for name, path in mods.items()}


def test_arrows_point_down_the_part_table():
    wrong = [f"{src} -> {dst}" for src, dsts in _graph().items() for dst in dsts
             if dst.split(".")[0] not in MAY_IMPORT[src.split(".")[0]]]
    assert not wrong, wrong


def test_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the path, 2: done
    cycles: list[list[str]] = []

    def visit(v: str, path: list[str]) -> None:
        state[v] = 1
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                cycles.append(path[path.index(w):] + [w])
            elif w not in state:
                visit(w, path + [w])
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v, [v])
    assert not cycles, cycles[:3]


def test_the_checker_sees_arrows():
    """The walk above finds a real import (so a silent parse cannot pass the two tests)."""
    graph = _graph()
    assert "foundation.config" in graph["host.keys"]
    assert "foundation.errors" in graph["foundation.config"]
