"""The external PLC tools of the tests (matiec's iec2c, the OpenPLC runtime): where they are and
how to build them once per session. Their folder is `shared/tools` in an ancestor of the checkout
(CI has it), or $FLEXSORT_TOOLS."""
from __future__ import annotations

import os
import select
import subprocess
from pathlib import Path

import pytest

from plc_logic.gate import mbap_frame

REPO = Path(__file__).resolve().parents[2]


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


def openplc_runtime(program: Path, port: int, log: Path) -> subprocess.Popen:
    """Start shared/tools/openplc/run.sh on `program` (builds it once, then ready in a fraction of
    a second); returns once Modbus TCP listens on 127.0.0.1:`port`. Stop it with `stop()`."""
    run = tool("openplc") / "run.sh"
    tool("matiec")
    err = log.open("w")
    proc = subprocess.Popen([str(run), str(program), str(port)], stdout=subprocess.PIPE, stderr=err, text=True)
    ready, _, _ = select.select([proc.stdout], [], [], 900)  # a first build takes minutes
    line = proc.stdout.readline() if ready else "openplc: no answer within 900 s"
    if not line.startswith("openplc: modbus on"):
        stop(proc)
        raise AssertionError(f"OpenPLC did not start: {line.strip()} {log.read_text()[-3000:]}")
    return proc


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM (run.sh then quits the runtime), by PID."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


class ModbusWrites:
    """A Modbus TCP relay on 127.0.0.1 in front of `upstream` that records the registers every
    write request touches (FC 6, 16, 22, 23; coils FC 5, 15 as ('coil', ...)), to show that a client
    wrote nothing outside its own registers."""

    def __init__(self, upstream: tuple[str, int]):
        import socket
        import threading

        self.upstream = upstream
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.registers: set[int] = set()
        self.coils: set[int] = set()
        self.requests = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        import socket
        import threading

        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            server = socket.create_connection(self.upstream)
            threading.Thread(target=self._pump, args=(client, server), daemon=True).start()

    def _note(self, pdu: bytes) -> None:
        fc = pdu[0]
        self.requests += 1
        if fc in (6, 16, 22, 23):
            start = int.from_bytes(pdu[5:7] if fc == 23 else pdu[1:3], "big")
            count = 1 if fc in (6, 22) else int.from_bytes(pdu[7:9] if fc == 23 else pdu[3:5], "big")
            self.registers.update(range(start, start + count))
        elif fc in (5, 15):
            start = int.from_bytes(pdu[1:3], "big")
            self.coils.update(range(start, start + (1 if fc == 5 else int.from_bytes(pdu[3:5], "big"))))

    def _pump(self, client, server) -> None:
        try:
            while True:
                request = mbap_frame(client)
                self._note(request[7:])
                server.sendall(request)
                client.sendall(mbap_frame(server))
        except OSError:
            pass
        finally:
            client.close()
            server.close()

    def close(self) -> None:
        self.listener.close()
