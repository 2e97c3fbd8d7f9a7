"""`flexsort hil sweep` end to end: the same sweep.csv on every executor (this process, a process
pool, a Dask LocalCluster, a Dask scheduler and worker started as their own processes), the plots
showing what their titles name, --resume after a SIGKILL, a failed cell among good ones."""
from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from flexsort_cli import COMMAND, ROOT, assert_user_error, flexsort, flexsort_here

# two keys × three values × two seeds, short runs
GRID = ["paper", "--vary", "valves.open_latency_s=0.004:0.006:3", "--values", "belt.speed_mps=1.3,1.4,1.5",
        "--seeds", "2", "--set", "sim.duration_s=3", "--no-progress"]
DASK = Path(sys.executable).parent / "dask"


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "local"
    p = flexsort("hil", "sweep", *GRID, "--out", out, timeout=600)
    assert p.returncode == 0, p.stderr
    return out


def test_sweep_csv_has_the_grid_and_every_scalar_of_hil_run(local_sweep: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    rows = _rows(local_sweep / "sweep.csv")
    assert len(rows) == 3 * 3 * 2
    assert [(r["valves.open_latency_s"], r["belt.speed_mps"], r["seed"]) for r in rows[:3]] == [
        ("0.004", "1.3", "1"), ("0.004", "1.3", "2"), ("0.004", "1.4", "1")]
    # one cell is exactly `hil run --json` of its overrides
    r = rows[5]
    p = flexsort_here(capsys, "hil", "run", "paper", "--set", "sim.duration_s=3", "--set",
                      f"valves.open_latency_s={r['valves.open_latency_s']}", "--set",
                      f"belt.speed_mps={r['belt.speed_mps']}", "--set", f"sim.seed={r['seed']}", "--json")
    m = json.loads(p.stdout)
    for k, v in m.items():
        if k in ("wall_seconds", "real_time_factor"):
            assert k not in r
        elif isinstance(v, dict):
            for sub, x in v.items():
                assert r[f"{k}_{sub}"] == ("" if x is None else repr(x) if isinstance(x, float) else str(x))
        else:
            assert r[k] == ("" if v is None else repr(v) if isinstance(v, float) else str(v)), k
    timing = _rows(local_sweep / "timing.csv")
    assert len(timing) == len(rows) and all(float(t["wall_seconds"]) > 0 for t in timing)
    # summary: mean and worst over the two seeds
    summary = _rows(local_sweep / "summary.csv")
    assert len(summary) == 9
    s = summary[0]
    perf = [float(x["sorting_performance"]) for x in rows[:2]]
    assert float(s["sorting_performance_mean"]) == pytest.approx(np.mean(perf))
    assert float(s["sorting_performance_worst"]) == min(perf)
    p99 = [float(x["blow_onset_error_mm_p99"]) for x in rows[:2]]
    assert float(s["blow_onset_error_mm_p99_worst"]) == max(p99)


def _envelope_by_hand(summary: list[dict[str, str]], pmin: float, amin: float) -> dict[str, tuple[str, str]]:
    """(first passing speed, last of the passing run from it) per latency."""
    out = {}
    for lat in ("0.004", "0.005", "0.006"):
        ok = []
        for v in ("1.3", "1.4", "1.5"):
            s = next(r for r in summary if r["valves.open_latency_s"] == lat and r["belt.speed_mps"] == v)
            ok.append(float(s["sorting_performance_worst"]) >= pmin and float(s["sorting_accuracy_worst"]) >= amin)
        lo = ok.index(True) if True in ok else None
        hi = lo
        while hi is not None and hi + 1 < 3 and ok[hi + 1]:
            hi += 1
        out[lat] = ("", "") if lo is None else (("1.3", "1.4", "1.5")[lo], ("1.3", "1.4", "1.5")[hi])
    return out


def test_envelope_csv_walks_the_second_axis(local_sweep: Path) -> None:
    env = _rows(local_sweep / "envelope.csv")
    summary = _rows(local_sweep / "summary.csv")
    assert [r["valves.open_latency_s"] for r in env] == ["0.004", "0.005", "0.006"]
    assert {r["valves.open_latency_s"]: (r["belt.speed_mps_min"], r["belt.speed_mps_max"]) for r in env} == \
        _envelope_by_hand(summary, 0.97, 0.95)
    # with thresholds every cell meets, the envelope is the whole range
    from hil.sweep_spec import Axis, Sweep
    from hil.sweep_summary import envelope_rows, per_cell

    sweep = Sweep(None, "paper", axes=[Axis("valves.open_latency_s", ("0.004", "0.005", "0.006")),
                                       Axis("belt.speed_mps", ("1.5", "1.3", "1.4"))],
                  performance_min=0.0, accuracy_min=0.0)
    _, rows = envelope_rows(sweep, per_cell(sweep, _rows(local_sweep / "sweep.csv")))
    assert [(r["belt.speed_mps_min"], r["belt.speed_mps_max"]) for r in rows] == [("1.3", "1.5")] * 3
    assert all("beyond" in r["note"] and "limited_by" not in r for r in rows)
    for r in env:
        if r["belt.speed_mps_first_failing"]:
            assert r["limited_by"] and set(r["limited_by"].split(", ")) <= {"sorting_performance", "sorting_accuracy"}


def test_plots_show_what_their_titles_name(local_sweep: Path) -> None:
    from hil.sweep_plots import envelope_figure, metric_figure, onset_figure
    from hil.sweep_spec import Axis, Sweep
    from hil.sweep_summary import per_cell

    for name, words in (("performance", "sorting performance"), ("accuracy", "sorting accuracy"),
                        ("onset_p99", "p99 against its floor"), ("envelope", "envelope")):
        img = Image.open(local_sweep / f"{name}.png")
        assert img.size[0] > 400 and img.size[1] > 300
        assert words in img.info["Title"].replace("\n", " ")
        assert len(np.unique(np.asarray(img.convert("RGB")).reshape(-1, 3), axis=0)) > 20  # not blank

    sweep = Sweep(ROOT / "config/scenarios/paper.toml", "paper", axes=[
        Axis("valves.open_latency_s", ("0.004", "0.005", "0.006")), Axis("belt.speed_mps", ("1.3", "1.4", "1.5"))])
    stats = per_cell(sweep, _rows(local_sweep / "sweep.csv"))
    summary = _rows(local_sweep / "summary.csv")

    def grid(col: str) -> np.ndarray:  # rows: belt speed (y), columns: latency (x)
        return np.array([[float(next(r for r in summary if r["valves.open_latency_s"] == x and
                                     r["belt.speed_mps"] == y)[col]) for x in ("0.004", "0.005", "0.006")]
                         for y in ("1.3", "1.4", "1.5")])

    for metric in ("sorting_performance", "sorting_accuracy"):
        ax = metric_figure(sweep, stats, metric).axes[0]
        assert metric.replace("_", " ") in ax.get_title()
        assert ax.get_xlabel() == "valves.open_latency_s" and ax.get_ylabel() == "belt.speed_mps"
        assert np.allclose(ax.images[0].get_array(), grid(f"{metric}_mean"))
    ax = onset_figure(sweep, stats).axes[0]
    lines = {ln.get_label(): ln.get_ydata() for ln in ax.get_lines()}
    assert np.allclose(lines["belt.speed_mps=1.4: p99"], grid("blow_onset_error_mm_p99_mean")[1])
    assert np.allclose(lines["belt.speed_mps=1.4: floor"], grid("blow_onset_floor_mm_mean")[1])
    ax = envelope_figure(sweep, stats).axes[0]
    env = {r["valves.open_latency_s"]: r["belt.speed_mps_max"] for r in _rows(local_sweep / "envelope.csv")}
    line = next(ln for ln in ax.get_lines() if ln.get_label().startswith("envelope"))
    expect = [float(env[x]) if env[x] else np.nan for x in ("0.004", "0.005", "0.006")]
    assert np.allclose(line.get_ydata(), expect, equal_nan=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def test_same_sweep_csv_on_every_executor(local_sweep: Path, tmp_path: Path) -> None:
    want = (local_sweep / "sweep.csv").read_bytes()
    for executor in ("local:2", "dask-local:2"):
        out = tmp_path / executor.replace(":", "_")
        p = flexsort("hil", "sweep", *GRID, "--out", out, "--executor", executor, timeout=600)
        assert p.returncode == 0, p.stderr
        assert (out / "sweep.csv").read_bytes() == want, executor
        workers = {t["worker"] for t in _rows(out / "timing.csv")}
        assert len(workers) >= 1 and all(w.split(":")[-1] != str(os.getpid()) for w in workers)

    port = _free_port()
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    sched = subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=ROOT)
    worker = None
    try:
        worker = subprocess.Popen([str(DASK), "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1", "--no-nanny",
                                   "--no-dashboard", "--host", "127.0.0.1"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=ROOT)
        _wait_for_port(port, sched)
        out = tmp_path / "dask"
        p = flexsort("hil", "sweep", *GRID, "--out", out, "--executor", f"dask://127.0.0.1:{port}", timeout=600)
        assert p.returncode == 0, p.stderr
        assert (out / "sweep.csv").read_bytes() == want
        assert {t["worker"].split(":")[-1] for t in _rows(out / "timing.csv")} == {str(worker.pid)}
    finally:
        if worker is not None:
            _stop(worker)
        _stop(sched)


def _wait_for_port(port: int, proc: subprocess.Popen, timeout: float = 60) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, "the dask scheduler exited"
        try:
            socket.create_connection(("127.0.0.1", port), 0.5).close()
            return
        except OSError:
            time.sleep(0.2)
    raise AssertionError("the dask scheduler did not listen")


def test_resume_after_sigkill_runs_each_cell_once(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    args = ["hil", "sweep", "paper", "--vary", "belt.speed_mps=1.2:1.5:4", "--seeds", "2",
            "--set", "sim.duration_s=3", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(COMMAND + args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    csv_path = out / "sweep.csv"
    try:
        end = time.monotonic() + 300
        while time.monotonic() < end and proc.poll() is None:
            if csv_path.exists() and csv_path.read_text().count("\n") >= 3:  # header + two finished runs
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    before = _rows(csv_path)
    assert 2 <= len(before) < 8
    first = {(r["belt.speed_mps"], r["seed"]): r["worker"] for r in _rows(out / "timing.csv")}
    with open(csv_path, "a", encoding="utf-8") as f:
        f.write("1.5,2,paper,flexi")  # a line torn by the kill
    p = flexsort(*args, "--resume", timeout=300)
    assert p.returncode == 0, p.stderr
    assert f"{len(before)} already in sweep.csv, {8 - len(before)} to run" in p.stderr
    assert "1 half-written row" in p.stderr
    after = _rows(csv_path)
    assert [(r["belt.speed_mps"], r["seed"]) for r in after] == [
        (v, s) for v in ("1.2", "1.3", "1.4", "1.5") for s in ("1", "2")]
    timing = _rows(out / "timing.csv")
    assert len(timing) == 8
    resumed = {t["worker"] for t in timing if (t["belt.speed_mps"], t["seed"]) not in first}
    assert len(resumed) == 1 and not resumed & set(first.values())  # the rest ran in the new process
    for t in timing:  # and the finished ones were not run again
        k = (t["belt.speed_mps"], t["seed"])
        if k in first:
            assert t["worker"] == first[k]
    # the same rows as a sweep that was never interrupted
    whole = tmp_path / "whole"
    p = flexsort(*args[:-1], str(whole), timeout=300)
    assert p.returncode == 0, p.stderr
    assert (whole / "sweep.csv").read_bytes() == csv_path.read_bytes()


def test_a_failed_cell_is_reported_and_the_others_go_on(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "failing"
    p = flexsort_here(capsys, "hil", "sweep", "paper", "--values", "plant.model=native,fmu", "--values",
                      "belt.speed_mps=1.3,1.4", "--set", "plant.fmu_path=/nonexistent/line.fmu",
                      "--set", "sim.duration_s=3", "--no-progress", "--out", out)
    assert p.returncode == 1
    err = [ln for ln in p.stderr.splitlines() if "failed" in ln]
    assert len(err) == 2 and all("plant.model=fmu" in ln and "plant.fmu_path" in ln for ln in err)
    assert "Traceback" not in p.stderr
    assert [r["plant.model"] for r in _rows(out / "sweep.csv")] == ["native", "native"]
    assert [(r["plant.model"], r["belt.speed_mps"]) for r in _rows(out / "failed.csv")] == [
        ("fmu", "1.3"), ("fmu", "1.4")]
    env = _rows(out / "envelope.csv")
    assert env[1]["plant.model"] == "fmu" and env[1]["limited_by"] == "no result"
    assert "2 runs failed" in p.stdout


def test_sweep_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "mine.toml"
    f.write_text('scenario = "paper"\nseeds = 1\nset = ["sim.duration_s=3"]\nperformance_min = 0.5\n'
                 '[[axis]]\nkey = "vision.latency_s"\nrange = [0.02, 0.04, 2]\n'
                 '[[axis]]\nkey = "host.strategy"\nvalues = ["depth-fixed", "flexible"]\n')
    out = tmp_path / "f"
    p = flexsort_here(capsys, "hil", "sweep", f, "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    rows = _rows(out / "sweep.csv")
    assert [(r["vision.latency_s"], r["host.strategy"], r["strategy"]) for r in rows] == [
        ("0.02", "depth-fixed", "depth-fixed"), ("0.02", "flexible", "flexible"),
        ("0.04", "depth-fixed", "depth-fixed"), ("0.04", "flexible", "flexible")]
    assert "from host.strategy" in p.stdout and "up to" in p.stdout
    # a sweep that already ran is not overwritten; --resume with nothing left runs nothing
    assert_user_error(flexsort_here(capsys, "hil", "sweep", f, "--out", out), "already holds a sweep", "--resume")
    p = flexsort_here(capsys, "hil", "sweep", f, "--out", out, "--resume", "--no-progress")
    assert p.returncode == 0 and "4 already in sweep.csv, 0 to run" in p.stderr
    assert_user_error(flexsort_here(capsys, "hil", "sweep", f, "--out", out, "--resume", "--set", "sim.seed=3"),
                      "sim.seed", "--seeds")


@pytest.mark.parametrize("args, words", [
    (["--vary", "belt.speed_mps=1:2"], ["--vary", "START:STOP:N"]),
    (["--vary", "belt.speedy=1:2:3"], ["belt.speedy", "unknown key"]),
    (["--vary", "host.strategy=1:2:3"], ["host.strategy", "--values"]),
    (["--values", "belt.speed_mps=1.2,,1.4"], ["belt.speed_mps", "empty"]),
    (["--values", "belt.speed_mps=1.2,-1"], ["belt.speed_mps", "> 0"]),
    (["--values", "sim.seed=1,2"], ["sim.seed", "--seeds"]),
    (["--vary", "belt.speed_mps=1:2:3", "--executor", "dusk://x:1"], ["--executor", "dask://HOST:PORT"]),
    (["--vary", "belt.speed_mps=1:2:3", "--executor", "local:0"], ["--executor", ">= 1"]),
    (["--vary", "belt.speed_mps=1:2:3", "--seeds", "0"], ["--seeds", ">= 1"]),
    (["--vary", "belt.speed_mps=1:2:3", "--accuracy-min", "1.5"], ["--accuracy-min", "[0, 1]"]),
    (["--vary", "belt.speed_mps=1:2:3", "--vary", "belt.speed_mps=1:2:2"], ["belt.speed_mps", "twice"]),
    ([], ["nothing to vary"]),
])
def test_bad_input_is_one_line(args: list[str], words: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert_user_error(flexsort_here(capsys, "hil", "sweep", "paper", "--out", tmp_path / "x", *args), *words)
    assert not (tmp_path / "x" / "sweep.csv").exists()


def test_no_scheduler_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = flexsort_here(capsys, "hil", "sweep", "paper", "--vary", "belt.speed_mps=1.3:1.4:2", "--set",
                      "sim.duration_s=2", "--out", tmp_path / "x", "--executor", f"dask://127.0.0.1:{_free_port()}")
    assert_user_error(p, "dask://127.0.0.1", "no Dask scheduler")


def test_progress_bar_with_time_left_only_when_asked_or_on_a_terminal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["hil", "sweep", "paper", "--vary", "belt.speed_mps=1.3:1.4:2", "--set", "sim.duration_s=2"]
    p = flexsort_here(capsys, *base, "--out", tmp_path / "a", "--progress")
    assert p.returncode == 0, p.stderr
    bar = p.stderr.splitlines()[-1]
    assert "2/2" in bar and "<" in bar and ("run/s" in bar or "s/run" in bar)  # done / total [elapsed<left, rate]
    p = flexsort("hil", *base[1:], "--out", tmp_path / "b")  # stderr is a pipe: no bar
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr and "2/2" not in p.stderr


def test_envelope_band_notes_and_a_third_axis(tmp_path: Path) -> None:
    """The envelope on made-up rows whose answer is known: a lower edge, a limit, a value that
    passes again above it; one set of plots per value of the third axis."""
    from hil.sweep_plots import write_plots
    from hil.sweep_spec import Axis, Sweep
    from hil.sweep_summary import envelope_rows, per_cell

    sweep = Sweep(None, "made-up", axes=[Axis("a.x", ("1", "2")), Axis("b.y", ("10", "20", "30", "40", "50")),
                                         Axis("c.z", ("p", "q"))])
    perf = {"10": 0.90, "20": 0.99, "30": 0.98, "40": 0.96, "50": 0.99}  # passes 20-30, fails 40, again at 50
    rows = []
    for x in ("1", "2"):
        for y, p in perf.items():
            for z in ("p", "q"):
                for seed, dp in (("1", 0.0), ("2", -0.001 if x == "1" else -0.02)):
                    rows.append({"a.x": x, "b.y": y, "c.z": z, "seed": seed, "sorting_performance": str(round(p + dp, 4)),
                                 "sorting_accuracy": "0.99", "coal_ejected_fraction": "0.0",
                                 "blow_onset_error_mm_p99": "1.0", "blow_onset_floor_mm": "0.9"})
    stats = per_cell(sweep, rows)
    _, env = envelope_rows(sweep, stats)
    assert [(r["c.z"], r["a.x"]) for r in env] == [("p", "1"), ("p", "2"), ("q", "1"), ("q", "2")]
    one = env[0]  # x = 1: the worst of the seeds is 0.001 under the table
    assert (one["b.y_min"], one["b.y_max"], one["b.y_first_failing"]) == ("20", "30", "40")
    assert one["limited_by"] == "sorting_performance"
    assert one["sorting_performance_worst_at_failing"] == pytest.approx(0.959)
    assert "fails below 20" in one["note"] and "passes again at 50" in one["note"]
    two = env[1]  # x = 2: seed 2 is 0.02 under: 0.97 at 20, 0.96 at 30 -> only 20 passes
    assert (two["b.y_min"], two["b.y_max"], two["b.y_first_failing"]) == ("20", "20", "30")
    files = write_plots(sweep, stats, tmp_path)
    assert sorted(f.name for f in files) == sorted(f"{n}__c.z={z}.png" for n in ("performance", "accuracy",
                                                                                  "onset_p99", "envelope")
                                                   for z in ("p", "q"))
    assert "c.z=q" in Image.open(tmp_path / "envelope__c.z=q.png").info["Title"]
