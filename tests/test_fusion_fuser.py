"""The streaming fuser on scenes of known pieces: the issue's done-when, policies, offsets, bad input."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from foundation.config import load_config
from host.fusion.fuser import Fuser
from host.fusion.keys import decide_by_m
from hil.scene_render import DepthRenderer, make_scene, run_scene, score
from host.plan_stream import LinePlanner
from host.planner import Planner

CFG = load_config(None, ["belt.speed_mps=1.4"])
PPM = CFG.encoder.pulses_per_m


@lru_cache(maxsize=None)
def done_when_run(fps):
    """400 pieces at 1.4 m/s, half of them in touching clusters of 2-3, 2 mm NIR position noise."""
    scene = make_scene(CFG, n=400, touching=0.5, fps=fps, seed=21)
    errors: list[str] = []
    fuser = Fuser(CFG, on_error=errors.append)
    records = run_scene(scene, fuser, DepthRenderer(CFG, noise_m=0.001, seed=7))
    return scene, fuser, records, errors


@pytest.mark.parametrize("fps", [30.0, None])
def test_done_when_sizes_within_5_percent_p95_and_99_percent_associated(fps):
    scene, fuser, records, errors = done_when_run(fps)
    assert not errors
    assert len(scene.touching_ids) >= 150  # the scene really has touching pieces
    s = score(scene, records)
    assert s.gangue >= 150
    assert s.association >= 0.99, (s.wrong, s.missing)
    p95 = s.p95()
    assert np.all(p95 <= 0.05), p95
    # every NIR detection gets exactly one record, none invented
    assert sorted(r["id"] for r in records) == sorted(p.id for p in scene.pieces)
    assert fuser.stats.depth_only <= 0.01 * len(scene.pieces)
    assert fuser.pending == (0, 0)


def test_touching_gangue_is_associated_with_its_own_depth_piece():
    scene, _, records, _ = done_when_run(30.0)
    touching_gangue = [p for p in scene.pieces if p.id in scene.touching_ids and p.cls == "gangue"]
    by_id = {r["id"]: r for r in records}
    right = sum(1 for p in touching_gangue if by_id[p.id]["depth"]
                and abs(by_id[p.id]["x_m"] - p.x_at(by_id[p.id]["encoder"], PPM)) < 0.01
                and abs(by_id[p.id]["y_m"] - p.y_m) < 0.01)
    assert right >= 0.99 * len(touching_gangue)


def test_fused_lines_are_planned_without_errors():
    _, _, records, _ = done_when_run(30.0)
    import json

    out = LinePlanner(Planner(CFG)).plan_lines([json.dumps(r) for r in records])
    parsed = [json.loads(o) for o in out]
    assert not [p for p in parsed if "error" in p]
    assert sum("fire_pulse" in p for p in parsed) == sum(r["class"] == "gangue" for r in records)


def test_two_camera_offset_is_what_aligns_them():
    """The same streams with depth_camera.offset_m wrong by 10 cm: the association collapses."""
    scene = make_scene(CFG, n=120, touching=0.3, fps=30, seed=3)
    right = score(scene, run_scene(scene, Fuser(CFG), DepthRenderer(CFG, noise_m=0.001, seed=1)))
    wrong_cfg = CFG.with_values({"depth_camera.offset_m": CFG.depth_camera.offset_m + 0.10})
    wrong_frames = DepthRenderer(CFG, noise_m=0.001, seed=1)  # rendered where the camera really is
    wrong = score(scene, run_scene(scene, Fuser(wrong_cfg), wrong_frames))
    assert right.association >= 0.99
    assert wrong.association < 0.2


@pytest.mark.parametrize("offset", [0.20, 0.90])
def test_other_camera_positions(offset):
    cfg = CFG.with_values({"depth_camera.offset_m": offset})
    scene = make_scene(cfg, n=100, touching=0.4, fps=30, seed=4)
    s = score(scene, run_scene(scene, Fuser(cfg), DepthRenderer(cfg, noise_m=0.001, seed=2)))
    assert s.association >= 0.98


def test_encoder_wrap_between_and_within_the_streams():
    """Counts wrapped as signed 32-bit, starting 1 m of belt before the wrap."""
    start = 2 ** 31 - 10_000
    scene = make_scene(CFG, n=60, touching=0.3, fps=30, seed=6, encoder0=start)
    wrap = lambda e: ((e + 2 ** 31) % 2 ** 32) - 2 ** 31  # noqa: E731
    fuser = Fuser(CFG)
    out = []
    for kind, obj, enc in scene.events(DepthRenderer(CFG, noise_m=0.001, seed=3)):
        if kind == "nir":
            out += fuser.feed_nir(dict(obj, encoder=wrap(obj["encoder"])))
        else:
            out += fuser.feed_frame(obj, wrap(enc))
    out += fuser.flush()
    assert any(r["encoder"] < 0 for r in out) and any(r["encoder"] > 2 ** 30 for r in out)
    unwrapped = [dict(r, encoder=r["encoder"] + (2 ** 32 if r["encoder"] < 0 else 0)) for r in out]
    s = score(scene, unwrapped)
    assert s.association >= 0.98


def _missing_depth_scene():
    scene = make_scene(CFG, n=80, touching=0.0, fps=30, seed=9)
    hidden = {p.id for p in scene.pieces[::4]}
    visible = [p for p in scene.pieces if p.id not in hidden]
    shown = type(scene)(visible, scene.nir, scene.frame_encoders, scene.cfg)
    return scene, shown, hidden


@pytest.mark.parametrize("policy", ["nir-authoritative", "both-agree"])
def test_policies_for_gangue_the_depth_camera_missed(policy):
    cfg = CFG.with_values({"fusion.policy": policy})
    scene, shown, hidden = _missing_depth_scene()
    fuser = Fuser(cfg)
    records = run_scene(shown, fuser, DepthRenderer(cfg, noise_m=0.001, seed=4))
    by_id = {r["id"]: r for r in records}
    hidden_gangue = [p for p in scene.pieces if p.id in hidden and p.cls == "gangue"]
    assert hidden_gangue
    for p in hidden_gangue:
        if policy == "nir-authoritative":
            r = by_id[p.id]
            assert r["depth"] is False and "nir-only" in r["flags"]
            assert r["h_m"] == pytest.approx(cfg.fusion.nir_only_h_ratio * min(r["a_m"], r["b_m"]), abs=2e-6)
        else:
            assert p.id not in by_id
    assert fuser.stats.unconfirmed == (len(hidden_gangue) if policy == "both-agree" else 0)
    assert fuser.stats.nir_only == len(hidden)
    seen = [p for p in scene.pieces if p.id not in hidden]
    assert all(by_id[p.id]["depth"] for p in seen)


def test_depth_piece_without_nir_is_not_planned():
    scene = make_scene(CFG, n=40, touching=0.0, fps=30, seed=10)
    dropped = {o["id"] for o in scene.nir[::5]}
    shown = type(scene)(scene.pieces, [o for o in scene.nir if o["id"] not in dropped], scene.frame_encoders, CFG)
    fuser = Fuser(CFG)
    records = run_scene(shown, fuser, DepthRenderer(CFG, noise_m=0.001, seed=4))
    assert not dropped & {r["id"] for r in records}
    assert fuser.stats.depth_only == len(dropped)
    assert len(fuser.depth_only) == len(dropped)


def test_dead_depth_camera_nir_gangue_is_decided_by_the_deadline():
    """No depth frame after the first seconds: NIR gangue is still planned, in time."""
    scene = make_scene(CFG, n=60, touching=0.0, fps=30, seed=12)
    cut = scene.frame_encoders[len(scene.frame_encoders) // 3]
    fuser = Fuser(CFG)
    late = []
    records = []
    for kind, obj, enc in scene.events(DepthRenderer(CFG, noise_m=0.001, seed=4)):
        if kind == "frame" and enc > cut:
            res = fuser.tick(enc)  # the belt goes on (e.g. the PLC's encoder), the camera is silent
        else:
            res = fuser.feed_nir(obj) if kind == "nir" else fuser.feed_frame(obj, enc)
        for r in res:
            x_now = r["x_m"] + (enc - r["encoder"]) / PPM
            late.append(x_now)
        records += res
    records += fuser.flush()  # the NIR lines after the last frame
    assert {r["id"] for r in records} == {p.id for p in scene.pieces}
    assert max(late) <= decide_by_m(CFG) + 0.05  # within one frame step of the deadline
    assert fuser.stats.nir_only > 10


def test_default_deadline_follows_the_depth_view_and_the_discharge():
    assert decide_by_m(CFG) == pytest.approx(CFG.depth_camera.offset_m + 0.45 + 0.15 + 0.05)
    short = CFG.with_values({"geometry.camera_to_discharge_m": 1.0, "depth_camera.offset_m": 0.4})
    assert decide_by_m(short) == pytest.approx(0.95)
    upstream = CFG.with_values({"depth_camera.offset_m": -0.6})
    assert decide_by_m(upstream) == pytest.approx(0.15 + 0.04 + 0.2)
    assert decide_by_m(CFG.with_values({"fusion.decide_by_m": 1.3})) == 1.3
    from foundation.errors import ConfigError

    for bad in ({"fusion.decide_by_m": 1.6}, {"fusion.decide_by_m": 0.9}, {"fusion.decide_by_m": 0.1}):
        with pytest.raises(ConfigError, match="fusion"):
            CFG.with_values(bad)


def test_coal_lines_can_be_left_out():
    cfg = CFG.with_values({"fusion.emit_coal": False})
    scene = make_scene(cfg, n=40, touching=0.0, fps=30, seed=13)
    records = run_scene(scene, Fuser(cfg), DepthRenderer(cfg, noise_m=0.001, seed=4))
    assert records and all(r["class"] == "gangue" for r in records)
    assert len(records) == sum(p.cls == "gangue" for p in scene.pieces)


def test_bad_nir_lines_and_frames_are_reported_and_the_stream_goes_on():
    scene = make_scene(CFG, n=40, touching=0.0, fps=30, seed=14)
    errors: list[str] = []
    fuser = Fuser(CFG, on_error=errors.append)
    bad_nir = ['{"id": 1, "encoder": 5, "class": "gangue"', {"id": 2, "class": "gangue"},
               {"id": 3, "encoder": 1.5, "class": "gangue", "x_m": 0, "y_m": 0, "a_m": 0.1, "b_m": 0.1},
               {"id": 4, "encoder": 7, "class": "slate", "x_m": 0, "y_m": 0, "a_m": 0.1, "b_m": 0.1},
               {"id": 5, "encoder": 7, "class": "coal", "x_m": 0, "y_m": 0, "a_m": 0.9, "b_m": 0.1},
               {"id": 6, "encoder": 7, "class": "coal", "x_m": 0, "a_m": 0.1, "b_m": 0.1},
               {"id": 7, "encoder": 7, "class": "coal", "x_m": float("nan"), "y_m": 0, "a_m": 0.1, "b_m": 0.1},
               [1, 2, 3]]
    for b in bad_nir:
        assert fuser.feed_nir(b) == []
    assert fuser.stats.nir_errors == len(bad_nir) == len(errors)
    assert "missing field 'encoder'" in errors[1] and "unknown class" in errors[3]
    records = []
    frames_seen = 0
    for kind, obj, enc in scene.events(DepthRenderer(CFG, noise_m=0.001, seed=4)):
        if kind == "nir":
            records += fuser.feed_nir(obj)
            continue
        frames_seen += 1
        if frames_seen == 10:
            records += fuser.feed_frame(np.zeros((10, 10)), enc)  # wrong shape
            records += fuser.feed_frame(obj, "soon")  # not an encoder
        records += fuser.feed_frame(obj, enc)
        if frames_seen == 20:
            records += fuser.feed_frame(obj, enc)  # repeated
            records += fuser.feed_frame(obj, enc - 100)  # out of order
    records += fuser.flush()
    assert fuser.stats.frame_errors == 4
    assert any("shape (10, 10)" in e for e in errors)
    assert any("repeated" in e for e in errors) and any("out of encoder order" in e for e in errors)
    assert score(scene, records).association == 1.0


def test_heartbeats_advance_the_nir_frontier():
    """Depth camera upstream of the NIR camera: depth pieces wait for NIR; heartbeats release
    the ones no NIR detection will claim."""
    cfg = CFG.with_values({"depth_camera.offset_m": -0.6, "fusion.nir_wait_m": 0.15})
    fuser = Fuser(cfg)
    from hil.scene_render import TruthPiece

    p = TruthPiece("lonely", "gangue", -0.6, 0.5, 0.1, 0.1, 0.05)
    frame = DepthRenderer(cfg, noise_m=0.0).render([p], 0)
    fuser.feed_frame(frame, 0)
    fuser.feed_frame(np.zeros_like(frame), 6000)  # the piece has left the depth view complete
    assert fuser.pending == (0, 1)
    fuser.feed_nir({"encoder": 8000})  # heartbeat: the piece is now 0.2 m past the NIR line
    assert fuser.pending == (0, 0) and fuser.stats.depth_only == 1 and fuser.stats.nir_heartbeats == 1
