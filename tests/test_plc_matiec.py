"""The generated ST through a real IEC 61131-3 compiler: plain matiec iec2c, then gcc, then run
scan by scan against plc_logic.function_block on randomized scenarios (restarts on a retained
image, encoder jumps, stale writes, watchdog trips): identical data blocks after every scan."""
from __future__ import annotations

import struct
import subprocess
from pathlib import Path

import pytest

import plc_scenarios
from foundation.config import load_config
from plc_logic.function_block import FBParams
from plc_logic.generate import FILES, GENERATED, st
from plc_logic.layout import Layout
from plc_tools import build_matiec, iec2c

HARNESS = Path(__file__).resolve().parent / "c" / "fb_harness.c"
BASE = load_config()
SMALL = {"belt.lanes": 2, "plc.ring_capacity": 6, "plc.fire_log_capacity": 10, "plc.pending_capacity": 4,
         "plc.watchdog_s": 0.02, "plc.heartbeat_s": 0.005, "plc.max_duration_s": 0.006, "plc.scan_s": 0.001}
# capacities of 1: every loop of the FB runs over a one-value range
ONE = dict(SMALL, **{"belt.lanes": 1, "plc.ring_capacity": 1, "plc.fire_log_capacity": 1,
                     "plc.pending_capacity": 1})


@pytest.fixture(scope="session")
def matiec() -> Path:
    return build_matiec()


class Compiled:
    """The FB compiled from one configuration's ST, running in tests/c/fb_harness.c."""

    def __init__(self, matiec: Path, values: dict, work: Path):
        cfg = BASE.with_values(values)
        self.layout, self.params = Layout.from_config(cfg), FBParams.from_config(cfg)
        src = work / FILES["st"]
        src.write_text(st(self.layout, self.params))
        proc = iec2c(matiec, src, work)
        assert proc.returncode == 0, f"iec2c rejected the generated ST:\n{proc.stdout}{proc.stderr}"
        exe = work / "fb_harness"
        proc = subprocess.run(["gcc", "-O1", "-w", "-I", str(matiec / "lib" / "C"), "-I", str(work),
                               str(HARNESS), "-o", str(exe)], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"gcc failed on iec2c's C:\n{proc.stderr[-3000:]}"
        self.proc = subprocess.Popen([str(exe)], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        nregs, self.lanes = struct.unpack(">II", self._read(8))
        assert nregs * 2 == self.layout.size and self.lanes == self.layout.lanes

    def _read(self, n: int) -> bytes:
        data = self.proc.stdout.read(n)
        assert data is not None and len(data) == n, "the harness died"
        return data

    def __call__(self, image: bytearray, now: int, enc: int, restart: bool) -> plc_scenarios.Scan:
        self.proc.stdin.write(b"R" if restart else b"S")
        self.proc.stdin.write(struct.pack(">iI", enc, now) + bytes(image))
        self.proc.stdin.flush()
        out = self._read(self.layout.size + 4 * self.lanes + 1)
        n = self.layout.size
        return plc_scenarios.Scan(out[:n], list(struct.unpack(f">{self.lanes}I", out[n:-1])), bool(out[-1]))

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=10)


@pytest.fixture(scope="session")
def compiled(matiec, tmp_path_factory):
    built = {name: Compiled(matiec, values, tmp_path_factory.mktemp(f"st_{name}"))
             for name, values in (("small", SMALL), ("one", ONE))}
    yield built
    for c in built.values():
        c.close()


def test_the_checked_in_st_compiles_with_plain_iec2c(matiec, tmp_path):
    proc = iec2c(matiec, GENERATED / FILES["st"], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    pous = (tmp_path / "POUS.c").read_text()
    assert "FS_SORTER_body__" in pous and "FS_LOG(" in pous


@pytest.mark.parametrize("seed", range(12))
def test_compiled_st_matches_the_reference_scan_by_scan(compiled, seed):
    c = compiled["small"]
    h = plc_scenarios.compare(c.layout, c.params, c, seed, 1500)
    assert h["executed"] and h["fire_index"] > 20, h  # the traffic did exercise the FB


def test_the_scenarios_exercise_every_path(compiled):
    """Across the seeds above: restarts, watchdog trips, stale writes, late, clamped, rejected."""
    c = compiled["small"]
    totals: dict[str, int] = {}
    for seed in range(12):
        h = plc_scenarios.compare(c.layout, c.params, c, 100 + seed, 600)
        for k in ("restarts", "watchdog_trips", "stale_writes", "late", "clamped", "rejected", "overflow"):
            totals[k] = totals.get(k, 0) + h[k]
    assert all(totals.values()), totals


@pytest.mark.parametrize("seed", range(4))
def test_capacities_of_one_behave_the_same(compiled, seed):
    c = compiled["one"]
    h = plc_scenarios.compare(c.layout, c.params, c, seed, 1500)
    assert h["executed"], h
