"""The external PLC tools of the tests (matiec's iec2c, the OpenPLC runtime): where they are and
how to build them once per session. Their folder is `shared/tools` in an ancestor of the checkout
(CI has it), or $FLEXSORT_TOOLS."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def tools_dir() -> Path | None:
    env = os.environ.get("FLEXSORT_TOOLS")
    if env:
        return Path(env)
    for parent in REPO.parents:
        if (parent / "shared" / "tools").is_dir():
            return parent / "shared" / "tools"
    return None


def tool(name: str) -> Path:
    """The folder of tool `name`, or skip the test saying where it was looked for."""
    base = tools_dir()
    if base is None or not (base / name).is_dir():
        pytest.skip(f"no {name} tool folder (looked for shared/tools/{name} above {REPO} and $FLEXSORT_TOOLS)")
    return base / name


def build_matiec() -> Path:
    """Build iec2c once (build.sh caches it); the folder holding iec2c and lib/C."""
    folder = tool("matiec")
    proc = subprocess.run([str(folder / "build.sh")], capture_output=True, text=True, timeout=900)
    lines = proc.stdout.strip().splitlines()
    assert proc.returncode == 0 and lines, f"matiec build failed: {proc.stdout[-500:]} {proc.stderr[-2000:]}"
    return Path(lines[-1])


def iec2c(matiec: Path, source: Path, out_dir: Path) -> subprocess.CompletedProcess:
    """Plain iec2c (no relaxing option) on `source`, writing C into `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return subprocess.run([str(matiec / "iec2c"), "-I", str(matiec / "lib"), "-T", str(out_dir), str(source)],
                          capture_output=True, text=True, timeout=300)
