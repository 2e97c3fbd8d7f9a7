"""Running the real `flexsort` command in a subprocess, for the CLI tests."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_EXE = ROOT / ".venv" / "bin" / "flexsort"
COMMAND = [str(_EXE)] if _EXE.exists() else [sys.executable, "-m", "host.cli"]


def flexsort(*args: str, stdin: str | None = None, cwd: Path | str = ROOT,
             timeout: float = 60) -> subprocess.CompletedProcess:
    """`flexsort ARGS...` with `stdin` as its input; text stdout/stderr."""
    return subprocess.run(COMMAND + [str(a) for a in args], input=stdin, capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


def assert_user_error(proc: subprocess.CompletedProcess, *words: str) -> str:
    """Exit 2, exactly one line on stderr that names each of `words`, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def flexsort_here(capsys, *args: str) -> subprocess.CompletedProcess:
    """`flexsort ARGS...` run in this process through host.cli.main (quicker than a
    subprocess, for the many small error cases); same result shape as `flexsort`."""
    from host.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)
