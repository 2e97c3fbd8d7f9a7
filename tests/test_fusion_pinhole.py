"""Pinhole depth cameras: range frames back-projected to the belt give the pieces' true boxes,
heights and centres (not a fixed pixel size); bad readings; the calibration checks; the HIL."""
from __future__ import annotations

import math

import numpy as np
import pytest

from foundation.errors import ConfigError
from hil.pinhole_render import PinholeRenderer
from hil.scene_render import TruthPiece, make_scene, run_scene, score
from foundation.config import REPO_CONFIG, load_config
from host.fusion.camera import DepthCamera
from host.fusion.fuser import Fuser
from host.fusion.pinhole import project, rays

# a camera 1 m above the belt's middle that sees the whole 1.2 m belt, measured on a 2.5 mm grid
PINHOLE = ["depth_camera.model=pinhole", "depth_camera.offset_m=0.9", "depth_camera.across_origin_m=0.6",
           "depth_camera.height_m=1.0", "depth_camera.fx_px=400", "depth_camera.fy_px=400",
           "depth_camera.pixel_along_m=0.0025", "depth_camera.pixel_across_m=0.0025"]
CFG = load_config(None, PINHOLE)
PPM = CFG.encoder.pulses_per_m


def test_rays_and_projection_are_inverse_with_tilt_and_mounting():
    cfg = load_config(None, PINHOLE + ["depth_camera.tilt_along_deg=12", "depth_camera.tilt_across_deg=-7",
                                       "depth_camera.transpose=true", "depth_camera.flip_across=true",
                                       "depth_camera.cx_px=250", "depth_camera.fy_px=600"])
    cam = DepthCamera.from_config(cfg)
    kx, ky, kz = rays(cam)
    d = np.full(kx.shape, 0.8)
    r, c, dd = project(cam, cam.offset_m + d * kx, cam.across_origin_m + d * ky, cam.height_m + d * kz)
    rows, cols = np.mgrid[:cam.rows, :cam.cols]
    assert np.allclose(r, rows) and np.allclose(c, cols) and np.allclose(dd, 0.8)
    # the optical axis, turned downstream and to the left: the principal point sees downstream, y < the centre
    f_row = cam.fx_px  # (transposed: the raw columns run along the belt)
    i, j = int(round(cam.cx_px)), int(round(cam.cols - 1 - cam.cy_px))
    assert abs(kx[i, j] / -kz[i, j] - math.tan(math.radians(12))) < 2 / f_row
    assert ky[i, j] < 0


def test_pinhole_frames_give_metric_boxes_heights_and_centres():
    r = PinholeRenderer(CFG, noise_m=0.001, seed=1)
    # tall pieces (a 150 mm top is 15 % nearer the camera) and flat ones, under and off the axis
    pieces = [TruthPiece("a", "gangue", 0.90, 0.60, 0.12, 0.08, 0.15, 0.3),
              TruthPiece("b", "gangue", 0.78, 0.80, 0.10, 0.07, 0.12, 1.0),
              TruthPiece("c", "gangue", 1.05, 0.40, 0.15, 0.10, 0.04, 0.0),
              TruthPiece("d", "gangue", 0.75, 0.45, 0.08, 0.08, 0.06, 0.0)]
    fuser = Fuser(CFG)
    seg_out = fuser.segmenter.feed(fuser.pinhole.heights(r.render(pieces, 0), 0)[0], 0) + fuser.segmenter.flush()
    assert len(seg_out) == len(pieces)
    for d in seg_out:
        p = min(pieces, key=lambda q: math.hypot(q.x0_m - d.x_at(0, PPM), q.y_m - d.y_m))
        assert math.hypot(p.x0_m - d.x_at(0, PPM), p.y_m - d.y_m) < 0.004, p.id
        assert abs(d.a_m / p.box_a_m - 1) < 0.06 and abs(d.b_m / p.box_b_m - 1) < 0.06, (p.id, d)
        assert abs(d.h_m / p.h_m - 1) < 0.03, (p.id, d.h_m)


def test_invalid_readings_zero_or_nan_are_bare_belt_until_too_many():
    fuser = Fuser(CFG)
    r = PinholeRenderer(CFG, noise_m=0.001, seed=2, dropout=0.01, dtype=np.float32)
    p = TruthPiece("a", "gangue", 0.9, 0.6, 0.10, 0.08, 0.08)
    frame = r.render([p], 0)
    assert np.isnan(frame).sum() > 1000
    fuser.feed_frame(frame, 0)
    assert fuser.stats.frame_errors == 0 and fuser.segmenter.stats.invalid_pixels > 1000
    bad = np.zeros_like(frame)
    out = fuser.feed_frame(bad, 100)
    assert out == [] and fuser.stats.frame_errors == 1 and "no valid range" in fuser.errors[-1]


def test_a_view_that_reaches_the_horizon_is_a_config_error():
    with pytest.raises(ConfigError, match="horizon"):
        load_config(None, PINHOLE + ["depth_camera.tilt_along_deg=55", "depth_camera.fy_px=200"])
    with pytest.raises(ConfigError, match="model"):
        load_config(None, ["depth_camera.model=fisheye"])


# abutting frames see half of a piece's rows from the side: its far end is partly hidden
@pytest.mark.parametrize("fps,extra,least,p95", [(30.0, ["depth_camera.view_along_m=0.12"], 0.97, 0.08),
                                                  (None, [], 0.92, 0.14)])
def test_a_pinhole_feed_is_fused_like_a_height_map(fps, extra, least, p95):
    cfg = load_config(None, PINHOLE + extra)
    sc = make_scene(cfg, n=120, touching=0.4, fps=fps, seed=11)
    s = score(sc, run_scene(sc, Fuser(cfg), PinholeRenderer(cfg, noise_m=0.001, seed=3)))
    assert s.association >= least, (s.missing, s.wrong)
    assert (s.p95() < p95).all(), s.p95()


def test_the_hil_runs_the_fusion_path_with_a_pinhole_camera():
    from hil.harness import run
    from hil.metrics import metrics

    cfg = load_config(REPO_CONFIG / "scenarios" / "paper.toml",
                      ["sim.duration_s=15", "feeder.gangue_fraction=0.5"] + PINHOLE)
    res = run(cfg, progress=False)
    st = res.counters["fusion"]
    assert st["frames"] == st["frames_rendered"] > 10 and st["frame_errors"] == 0
    assert st["matched"] >= 0.97 * st["nir"]
    assert metrics(res)["sorting_performance"] >= 0.9
