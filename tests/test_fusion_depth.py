"""Depth segmentation on rendered frames of known pieces: sizes, heights, splits, frame edges, bad frames."""
from __future__ import annotations

import math

import numpy as np
import pytest

from foundation.config import load_config
from host.fusion.camera import DepthCamera, FrameError, frame_heights
from host.fusion.segment import DepthSegmenter, SegmentParams
from hil.scene_render import DepthRenderer, TruthPiece, make_scene, pack_pieces, touching_offset

CFG = load_config(None, [])
PPM = CFG.encoder.pulses_per_m
CAM = DepthCamera.from_config(CFG)


def segmenter(cfg=CFG) -> DepthSegmenter:
    cam = DepthCamera.from_config(cfg)
    return DepthSegmenter(cam, SegmentParams.from_config(cfg, cam))


def centred(p: TruthPiece, encoder: int, x: float, y: float) -> TruthPiece:
    """p placed with its centre at (x, y) when the encoder reads `encoder`."""
    return TruthPiece(p.id, p.cls, x - encoder / PPM, y, p.a_m, p.b_m, p.h_m, p.yaw_rad)


def one_frame(pieces, encoder=0, noise=0.001, seed=0, cfg=CFG, dtype=np.float32):
    seg = segmenter(cfg)
    frame = DepthRenderer(cfg, noise_m=noise, seed=seed, dtype=dtype).render(pieces, encoder)
    return seg.feed(frame, encoder) + seg.flush(), seg


def nearest(pieces, d, encoder):
    return min(pieces, key=lambda p: math.hypot(p.x_at(encoder, PPM) - d.x_at(encoder, PPM), p.y_m - d.y_m))


def rel(measured, true):
    return abs(measured / true - 1)


def test_isolated_pieces_box_and_height_within_5_percent():
    pieces = pack_pieces(CFG, 20, (CAM.upstream_edge_m + 0.12, CAM.upstream_edge_m + CAM.length_m - 0.12),
                         touching=0.0, seed=4)
    out, seg = one_frame(pieces)
    assert len(out) == len(pieces) == 20
    errs = []
    for d in out:
        p = nearest(pieces, d, 0)
        assert math.hypot(p.x_at(0, PPM) - d.x_at(0, PPM), p.y_m - d.y_m) < 0.004
        errs.append((rel(d.a_m, p.box_a_m), rel(d.b_m, p.box_b_m), rel(d.h_m, p.h_m)))
    assert np.max(errs) < 0.05, np.max(errs, axis=0)
    assert seg.stats.splits == 0


@pytest.mark.parametrize("seed", range(6))
def test_touching_pair_is_split_into_its_two_pieces(seed):
    rng = np.random.default_rng(seed)
    from hil.scene_render import random_piece
    a = centred(random_piece(rng, "a", "gangue"), 0, CAM.offset_m, 0.6)
    b0 = random_piece(rng, "b", "gangue")
    dx, dy = touching_offset(a, b0, rng.uniform(0, 2 * math.pi), overlap_m=0.0005)
    b = centred(b0, 0, a.x0_m + dx, a.y_m + dy)
    # they do touch: one blob before the split
    z = DepthRenderer(CFG, noise_m=0.0).heights([a, b], 0)
    from scipy import ndimage
    assert ndimage.label(z > CAM.min_height_m, structure=np.ones((3, 3)))[1] == 1
    out, seg = one_frame([a, b], seed=seed)
    assert len(out) == 2
    assert seg.stats.splits == 1 and all("split" in d.flags for d in out)
    for d in out:
        p = nearest([a, b], d, 0)
        assert rel(d.a_m, p.box_a_m) < 0.06 and rel(d.b_m, p.box_b_m) < 0.06 and rel(d.h_m, p.h_m) < 0.05


def test_one_elongated_piece_is_not_split():
    p = TruthPiece("long", "gangue", CAM.offset_m, 0.6, 0.20, 0.05, 0.03, yaw_rad=0.7)
    out, seg = one_frame([p], noise=0.0015)
    assert len(out) == 1 and seg.stats.splits == 0


def test_specks_under_min_area_are_ignored():
    piece = TruthPiece("p", "gangue", CAM.offset_m, 0.3, 0.08, 0.07, 0.04)
    speck = TruthPiece("s", "coal", CAM.offset_m, 0.9, 0.012, 0.012, 0.01)  # 113 mm² < 400 mm²
    out, seg = one_frame([piece, speck])
    assert len(out) == 1 and abs(out[0].y_m - 0.3) < 0.003
    assert seg.stats.specks >= 1


@pytest.mark.parametrize("fps", [None, 7.0, 30.0])
def test_pieces_cut_by_frame_edges_are_reported_once_and_whole(fps):
    """Abutting frames (every piece near an edge is cut) and overlapping frames at two rates."""
    scene = make_scene(CFG, n=120, touching=0.4, fps=fps, seed=5)
    r = DepthRenderer(CFG, noise_m=0.001, seed=1)
    seg = segmenter()
    out = []
    for kind, obj, enc in scene.events(r):
        if kind == "frame":
            out += seg.feed(obj, enc)
    out += seg.flush()
    assert len(out) == len(scene.pieces)
    seen = {}
    for d in out:
        # depth pieces carry the frame's encoder: compare in belt-fixed positions
        p = min(scene.pieces, key=lambda q: math.hypot(-q.x0_m - d.s_m, q.y_m - d.y_m))
        assert math.hypot(-p.x0_m - d.s_m, p.y_m - d.y_m) < 0.006
        assert p.id not in seen, f"{p.id} reported twice"
        seen[p.id] = d
        assert rel(d.a_m, p.box_a_m) < 0.07 and rel(d.b_m, p.box_b_m) < 0.07
    assert not any("edge-cut" in d.flags for d in out)


@pytest.mark.parametrize("transpose,flip_along,flip_across", [(False, True, False), (True, False, True), (True, True, True)])
def test_camera_mounting_options_give_the_same_pieces(transpose, flip_along, flip_across):
    cfg = CFG.with_values({"depth_camera.transpose": transpose, "depth_camera.flip_along": flip_along,
                           "depth_camera.flip_across": flip_across})
    pieces = pack_pieces(cfg, 8, (CAM.upstream_edge_m + 0.12, CAM.upstream_edge_m + CAM.length_m - 0.12), seed=9)
    ref, _ = one_frame(pieces)
    frame = DepthRenderer(cfg, noise_m=0.001, seed=0).render(pieces, 0)
    assert frame.shape == ((640, 480) if transpose else (480, 640))
    out, _ = one_frame(pieces, cfg=cfg)
    key = lambda d: (round(d.s_m, 4), round(d.y_m, 4))  # noqa: E731
    assert sorted(map(key, out)) == sorted(map(key, ref))


def test_png_counts_and_belt_plane_calibration():
    cfg = CFG.with_values({"depth_camera.belt_level_m": 0.5, "depth_camera.belt_slope_along": 0.02,
                           "depth_camera.belt_slope_across": -0.01, "depth_camera.unit_m": 0.0001})
    p = TruthPiece("p", "gangue", CAM.offset_m + 0.3, 1.0, 0.10, 0.09, 0.06)
    frame = DepthRenderer(cfg, noise_m=0.001, seed=3, dtype=np.uint16).render([p], 0)
    assert frame.dtype == np.uint16 and frame.min() > 4500  # the belt reads ~0.5 m
    out, _ = one_frame([p], cfg=cfg, dtype=np.uint16)
    assert len(out) == 1
    d = out[0]
    assert rel(d.a_m, 0.10) < 0.04 and rel(d.b_m, 0.09) < 0.04 and rel(d.h_m, 0.06) < 0.03
    # the same frame read without the belt plane: the bare belt reads 0.5 m above it, out of range
    plain = CFG.with_values({"depth_camera.unit_m": 0.0001})
    with pytest.raises(FrameError, match="out-of-range"):
        segmenter(plain).feed(frame, 0)


# -- bad frames ---------------------------------------------------------------------------

def test_bad_frames_raise_frame_error_and_leave_the_stream_usable():
    seg = segmenter()
    p = TruthPiece("p", "gangue", CAM.offset_m, 0.6, 0.1, 0.1, 0.05)
    r = DepthRenderer(CFG, noise_m=0.001, seed=0)
    good = r.render([p], 0)
    bad = {
        "shape": np.zeros((480, 639), np.float32),
        "3-D": np.zeros((480, 640, 3), np.float32),
        "dtype bool": np.zeros((480, 640), bool),
        "dtype complex": np.zeros((480, 640), complex),
        "object": np.zeros((480, 640), object),
        "not an array": [[0.0] * 640] * 480,
        "NaN": np.full((480, 640), np.nan, np.float32),
    }
    for name, frame in bad.items():
        with pytest.raises(FrameError):
            seg.feed(frame, 100)
    assert seg.stats.frames == 0
    out = seg.feed(good, 100) + seg.flush()
    assert len(out) == 1


def test_a_few_invalid_pixels_are_read_as_belt_and_counted():
    frame = DepthRenderer(CFG, noise_m=0.001, seed=0, dropout=0.01).render(
        [TruthPiece("p", "gangue", CAM.offset_m, 0.6, 0.1, 0.1, 0.05)], 0)
    assert np.isnan(frame).sum() > 1000
    out, seg = one_frame([], noise=0)
    seg = segmenter()
    out = seg.feed(frame, 0) + seg.flush()
    assert len(out) == 1 and seg.stats.invalid_pixels == np.isnan(frame).sum()


def test_repeated_and_out_of_order_frames_are_refused():
    seg = segmenter()
    f = np.zeros((480, 640), np.float32)
    seg.feed(f, 1000)
    with pytest.raises(FrameError, match="repeated"):
        seg.feed(f, 1000)
    with pytest.raises(FrameError, match="out of encoder order"):
        seg.feed(f, 999)
    assert seg.feed(f, 1500) == []


def test_dropped_frames_flag_the_pieces_cut_by_the_gap():
    """Abutting frames with one missing: the pieces across the hole are reported (flagged
    truncated), none twice, and the pieces away from the hole are whole."""
    scene = make_scene(CFG, n=80, touching=0.0, fps=None, seed=8)
    r = DepthRenderer(CFG, noise_m=0.001, seed=1)
    seg = segmenter()
    out = []
    frames = [(o, e) for k, o, e in scene.events(r) if k == "frame"]
    drop = len(frames) // 2
    for i, (f, e) in enumerate(frames):
        if i != drop:
            out += seg.feed(f, e)
    out += seg.flush()
    assert seg.stats.gaps == 1
    truncated = [d for d in out if "truncated" in d.flags]
    assert truncated
    ids = [min(scene.pieces, key=lambda q: math.hypot(-q.x0_m - d.s_m, q.y_m - d.y_m)).id for d in out]
    assert len(ids) == len(set(ids))
    whole = [d for d in out if "truncated" not in d.flags]
    assert len(whole) >= len(scene.pieces) - len(truncated) - 12  # the dropped frame's own pieces are lost


def test_frame_heights_checks_invalid_share():
    z = np.zeros((480, 640), np.float32)
    z[:10] = np.inf
    h, n_bad = frame_heights(CAM, z, 0.0)
    assert n_bad == 6400 and np.all(h[:10] == 0)
    z[:100] = np.nan
    with pytest.raises(FrameError, match="NaN or out-of-range"):
        frame_heights(CAM, z, 0.0)


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64, np.uint16])
def test_every_frame_dtype_renders_finite_readings_with_the_same_pieces(dtype):
    """Regression: float16/float64 frames came out with NaN around the pieces."""
    pieces = [centred(TruthPiece("p", "gangue", 0.0, 0.0, 0.10, 0.08, 0.05), 0, CAM.offset_m, 0.3),
              centred(TruthPiece("q", "gangue", 0.0, 0.0, 0.14, 0.12, 0.07), 0, CAM.offset_m + 0.1, 0.8)]
    frame = DepthRenderer(CFG, noise_m=0.001, seed=3, dtype=dtype).render(pieces, 0)
    assert frame.dtype == np.dtype(dtype)
    assert np.isfinite(frame.astype(np.float64)).all()
    found, _ = one_frame(pieces, dtype=dtype, seed=3)
    assert len(found) == 2
    for d in found:
        p = nearest(pieces, d, 0)
        assert rel(d.h_m, p.h_m) < 0.05 and rel(d.a_m, p.a_m) < 0.08 and rel(d.b_m, p.b_m) < 0.08


def test_a_piece_cut_by_the_view_when_the_stream_starts_is_flagged_edge_cut():
    # the first frame's downstream edge (its last canonical row) cuts a piece; another lies whole in view
    x_down = CAM.upstream_edge_m + CAM.length_m
    cut = TruthPiece("cut", "gangue", x_down - 0.02, 0.4, 0.10, 0.08, 0.05)
    whole = TruthPiece("whole", "gangue", CAM.offset_m, 0.8, 0.10, 0.08, 0.05)
    r = DepthRenderer(CFG, noise_m=0.001, seed=2)
    seg = segmenter()
    step = int(CAM.length_m * PPM)
    out = seg.feed(r.render([cut, whole], 0), 0) + seg.feed(r.render([cut, whole], step), step) + seg.flush()
    by_piece = {("cut" if abs(d.y_m - 0.4) < 0.02 else "whole"): d for d in out}
    assert "edge-cut" in by_piece["cut"].flags and abs(by_piece["cut"].a_m - 0.07) < 0.005
    assert "edge-cut" not in by_piece["whole"].flags and rel(by_piece["whole"].a_m, 0.10) < 0.05
