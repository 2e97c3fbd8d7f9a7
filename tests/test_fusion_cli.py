"""`flexsort fuse` over real subprocesses, files, folders and pipes."""
from __future__ import annotations

import io
import json
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from foundation.config import load_config
from host.fusion.frame_io import write_record
from hil.scene_render import DepthRenderer, make_scene, save_frame, score

CFG = load_config(None, [])
FLEXSORT = [str(Path(sys.executable).parent / "flexsort")]


def flexsort(*args, stdin: bytes | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(FLEXSORT + list(args), input=stdin, capture_output=True, timeout=120)


@lru_cache(maxsize=None)
def scene_events():
    scene = make_scene(CFG, n=40, touching=0.4, fps=8, seed=31)
    r = DepthRenderer(CFG, noise_m=0.001, seed=5, dtype=np.uint16)
    return scene, list(scene.events(r))


def write_scene(tmp: Path, names: str = "enc") -> tuple[Path, Path]:
    scene, events = scene_events()
    frames = tmp / "frames"
    frames.mkdir()
    nir = tmp / "nir.jsonl"
    index = []
    with nir.open("w") as f:
        k = 0
        for kind, obj, enc in events:
            if kind == "nir":
                f.write(json.dumps(obj) + "\n")
                continue
            suffix = ".png" if k % 2 else ".npy"
            name = f"{k:05d}_enc{enc}{suffix}" if names == "enc" else f"{k:05d}{suffix}"
            save_frame(frames / name, obj)
            index.append((name, enc))
            k += 1
    if names == "index":
        (frames / "index.csv").write_text("file,encoder\n" + "".join(f"{n},{e}\n" for n, e in index))
    return nir, frames


def records(stdout: bytes) -> list[dict]:
    return [json.loads(line) for line in stdout.decode().splitlines()]


@pytest.mark.parametrize("names", ["enc", "index"])
def test_folder_of_npy_and_png_frames(tmp_path, names):
    nir, frames = write_scene(tmp_path, names)
    res = flexsort("fuse", "--nir", str(nir), "--frames", str(frames), "--stats")
    assert res.returncode == 0, res.stderr
    out = records(res.stdout)
    scene, _ = scene_events()
    assert sorted(r["id"] for r in out) == sorted(p.id for p in scene.pieces)
    s = score(scene, out)
    assert s.association >= 0.97 and np.all(s.p95() <= 0.05)
    stats = json.loads(res.stderr.decode().strip().splitlines()[-1])
    assert stats["frames"] > 10 and stats["frame_errors"] == 0 and stats["matched"] == len(out)


def test_fused_output_pipes_into_plan(tmp_path):
    nir, frames = write_scene(tmp_path)
    fuse = subprocess.Popen(FLEXSORT + ["fuse", "--nir", str(nir), "--frames", str(frames)], stdout=subprocess.PIPE)
    plan = subprocess.run(FLEXSORT + ["plan"], stdin=fuse.stdout, capture_output=True, timeout=120)
    fuse.wait(timeout=60)
    assert fuse.returncode == 0 and plan.returncode == 0
    plans = records(plan.stdout)
    scene, _ = scene_events()
    assert len(plans) == len(scene.pieces)
    assert not [p for p in plans if "error" in p]
    assert sum("fire_pulse" in p for p in plans) == sum(p.cls == "gangue" for p in scene.pieces)


def test_frame_stream_on_stdin_with_bad_input(tmp_path):
    scene, events = scene_events()
    buf = io.BytesIO()
    nir = tmp_path / "nir.jsonl"
    with nir.open("w") as f:
        f.write("not json\n")
        for i, (kind, obj, enc) in enumerate(events):
            if kind == "nir":
                f.write(json.dumps(obj) + "\n")
            else:
                write_record(buf, obj, enc, ident=f"f{i}")
                if i == 30:
                    write_record(buf, np.zeros((3, 3), np.uint16), enc + 1, ident="tiny")
        f.write(json.dumps({"id": "z", "encoder": 10**6, "class": "gangue", "x_m": 0.05, "y_m": 0.2,
                            "a_m": 0.5, "b_m": 0.1}) + "\n")
    res = flexsort("fuse", "--nir", str(nir), "--frames", "-", stdin=buf.getvalue())
    assert res.returncode == 0
    err = res.stderr.decode()
    assert "nir line 1: not valid JSON" in err
    assert "frame tiny" in err and "shape (3, 3)" in err
    assert "a_m: 0.5 m is outside" in err
    assert "Traceback" not in err
    out = records(res.stdout)
    assert score(scene, out).association >= 0.97


def test_unreadable_frame_file_is_skipped(tmp_path):
    nir, frames = write_scene(tmp_path)
    (frames / "00003_enc999999.npy").write_bytes(b"garbage")
    res = flexsort("fuse", "--nir", str(nir), "--frames", str(frames))
    assert res.returncode == 0
    assert "frame 00003_enc999999.npy: cannot read" in res.stderr.decode()
    assert len(records(res.stdout)) == len(scene_events()[0].pieces)


def test_usage_and_config_errors_are_one_line_exit_2(tmp_path):
    nir = tmp_path / "nir.jsonl"
    nir.write_text("")
    for args in (["fuse", "--nir", str(nir), "--frames", str(tmp_path / "nope")],
                 ["fuse", "--nir", "-", "--frames", "-"],
                 ["fuse", "--nir", str(tmp_path / "missing.jsonl"), "--frames", str(tmp_path)],
                 ["fuse", "--nir", str(nir), "--frames", str(tmp_path), "--set", "fusion.policy=majority"],
                 ["fuse", "--nir", str(nir), "--frames", str(tmp_path), "--set", "fusion.decide_by_m=0.5"]):
        res = flexsort(*args)
        assert res.returncode == 2, args
        lines = res.stderr.decode().strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("flexsort: "), lines
    res = flexsort("fuse", "--help")
    assert res.returncode == 0 and b"--frames" in res.stdout and b"flexsort plan" in res.stdout


@pytest.mark.parametrize("wait", ["-1", "nan", "inf", "soon"])
def test_a_bad_sync_wait_is_a_usage_error(tmp_path, wait):
    nir, frames = write_scene(tmp_path)
    proc = flexsort("fuse", "--nir", str(nir), "--frames", str(frames), "--sync-wait", wait)
    assert proc.returncode == 2 and b"--sync-wait" in proc.stderr and b"Traceback" not in proc.stderr
    assert proc.stdout == b""
