"""The FMU plant (plant.model = fmu): the bundled PieceFlight source FMU built with cmake and a C
compiler (fmpy.build) into a fresh cache, stepped through fmpy's FMU2Slave; it lands the pieces where
the native plant does, a run's metrics follow, a user's FMU is really the one flown, and a bad
plant.fmu_path is one line.

These tests need cmake and a C/C++ compiler (CI has them): without them they fail, saying so."""
from __future__ import annotations

import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tests.support.flexsort_cli import assert_user_error, flexsort_here
from hil import fmu_load, harness, plant
from hil.valves import Blows
from foundation.config import REPO_CONFIG, load_config

PAPER = REPO_CONFIG / "scenarios" / "paper.toml"
TOL_M = 0.002  # native vs FMU landing


@pytest.fixture(scope="module", autouse=True)
def fresh_cache(tmp_path_factory):
    """Every FMU of this module is built anew, into a cache of its own."""
    missing = [t for t in ("cmake", "cc", "c++") if shutil.which(t) is None]
    if missing:
        pytest.fail(f"the FMU plant tests need cmake and a C and C++ compiler; not on PATH: {', '.join(missing)} "
                    "(apt-get install cmake gcc g++)")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FLEXSORT_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def feed():
    """A short paper run (direct cameras), and the inputs of its flights."""
    cfg = load_config(PAPER, ["sim.duration_s=25", "vision.depth_frames=false"])
    r = harness.run(cfg, "paper", progress=False)
    p = r.pieces
    return cfg, r, (r.t_edge_us, r.v_leave, p.lane, p.a_m, p.b_m, p.h_m, p.y_m, p.mass_kg, r.blows)


def _fly(cfg, args, trace=()):
    rng = harness._streams(cfg.sim.seed)["plant"]
    rng.standard_normal(len(args[0]))  # as the harness: the leaving speeds first, then the flights
    return plant.fly(cfg, *args, rng, trace=trace)


def _copy_bundled(dest: Path) -> Path:
    shutil.copytree(fmu_load.BUNDLED, dest, ignore=shutil.ignore_patterns("binaries", "__pycache__"))
    return dest


def test_fmu_lands_pieces_where_the_native_plant_does(feed):
    cfg, _, args = feed
    native = _fly(cfg, args, trace=(0,))
    fmu = _fly(cfg.with_values({"plant.model": "fmu"}), args, trace=(0,))
    blown = native.jet_dv_mps >= cfg.bins.hit_min_dv_mps
    assert blown.sum() >= 40 and (~blown).sum() >= 100
    d = np.abs(fmu.landing_m - native.landing_m)
    assert np.all(np.isfinite(fmu.landing_m))
    assert d[blown].max() < TOL_M and d[~blown].max() < TOL_M, (d[blown].max(), d[~blown].max())
    # the jets did the same to the same pieces, first reached them at the same place
    assert np.allclose(fmu.jet_dv_mps, native.jet_dv_mps, atol=0.01)
    assert np.array_equal(np.isnan(fmu.jet_x_m), np.isnan(native.jet_x_m))
    assert np.nanmax(np.abs(fmu.jet_x_m - native.jet_x_m)) < TOL_M
    assert np.array_equal(fmu.blows, native.blows)
    # the blown gangue really flew further than it would unblown (the force went in)
    assert np.median(fmu.landing_m[blown]) > np.median(fmu.landing_m[~blown]) + 0.2
    t, x, z = fmu.paths[0]
    assert t[0] == 0 and z[0] == pytest.approx(args[5][0] / 2) and x[-1] == pytest.approx(fmu.landing_m[0])


def test_hil_run_with_the_fmu_plant_gives_the_native_metrics(capsys):
    common = ["hil", "run", "paper", "--set", "sim.duration_s=20", "--set", "vision.depth_frames=false",
              "--json", "--no-progress"]
    native = json.loads(flexsort_here(capsys, *common).stdout)
    p = flexsort_here(capsys, *common, "--set", "plant.model=fmu")
    assert p.returncode == 0, p.stderr
    fmu = json.loads(p.stdout)
    assert fmu["gangue"] == native["gangue"] > 30
    for k in ("gangue_hit", "gangue_sorted", "coal_ejected"):
        assert abs(fmu[k] - native[k]) <= 1, (k, fmu[k], native[k])
    for k in ("sorting_performance", "sorting_accuracy"):
        assert abs(fmu[k] - native[k]) <= 0.02, (k, fmu[k], native[k])
    assert fmu["blow_onset_error_mm"] == native["blow_onset_error_mm"]  # the plant does not change the timing


def test_a_user_fmu_file_is_the_one_flown(feed, tmp_path):
    """A source-only .fmu whose doStep ignores its inputs: built from the .fmu, it flies every piece
    as if never blown — the jet force really reaches the FMU through Fx, Fz, and plant.fmu_path is used."""
    cfg, _, args = feed
    src = _copy_bundled(tmp_path / "deaf")
    c = src / "sources" / "PieceFlight.c"
    text = c.read_text()
    assert "jx = r[VR_FX] / r[VR_MASS], jz = r[VR_FZ] / r[VR_MASS]" in text
    c.write_text(text.replace("jx = r[VR_FX] / r[VR_MASS], jz = r[VR_FZ] / r[VR_MASS]", "jx = 0, jz = 0"))
    fmu_file = tmp_path / "deaf.fmu"
    with zipfile.ZipFile(fmu_file, "w") as z:
        for f in sorted(src.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(src).as_posix())
    deaf = _fly(cfg.with_values({"plant.model": "fmu", "plant.fmu_path": str(fmu_file)}), args)
    b = args[-1]
    no_blows = Blows(b.lane[:0], b.mask[:0], b.on_us[:0], b.off_us[:0], b.pressure_pa[:0])
    unblown = _fly(cfg, args[:-1] + (no_blows,))
    assert np.abs(deaf.landing_m - unblown.landing_m).max() < TOL_M
    assert np.any(deaf.jet_dv_mps > 1.0)  # while the plant did compute and send the jet force
    built = list((Path(os.environ["FLEXSORT_CACHE_DIR"]) / "fmu").glob("deaf-*-built/binaries/*/PieceFlight.*"))
    assert len(built) == 1


def test_bad_fmu_path_or_variable_is_one_line(capsys, tmp_path):
    run = ["hil", "run", "paper", "--set", "sim.duration_s=2", "--set", "plant.model=fmu", "--no-progress"]
    assert_user_error(flexsort_here(capsys, *run, "--set", f"plant.fmu_path={tmp_path / 'nope.fmu'}"),
                      "plant.fmu_path", "no such file")
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    assert_user_error(flexsort_here(capsys, *run, "--set", f"plant.fmu_path={junk}"), "plant.fmu_path", "not an FMU")
    src = _copy_bundled(tmp_path / "nofz")
    md = src / "modelDescription.xml"
    md.write_text(md.read_text().replace('name="Fz"', 'name="Fy"'))
    assert_user_error(flexsort_here(capsys, *run, "--set", f"plant.fmu_path={src}"), "plant.fmu_path", "'Fz'")
    assert_user_error(flexsort_here(capsys, *run, "--set", "plant.model=modelica"), "plant.model")


def test_no_cmake_is_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # no cmake here
    src = _copy_bundled(tmp_path / "fresh")  # not built yet, not loaded yet
    line = assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--set", "plant.model=fmu", "--set",
                                           f"plant.fmu_path={src}", "--no-progress"), "plant.model", "cmake")
    assert "fresh" in line
