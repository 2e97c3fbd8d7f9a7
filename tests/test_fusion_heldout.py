"""Held-out scenes (tests/heldout_scenes.py: shapes, postures, clusters with valleys and steps,
made without the rig's renderer) through `flexsort fuse` alone: each gangue fused with its own
depth piece, boxes, heights and centres within the issue's bounds."""
from __future__ import annotations

import numpy as np
import pytest

from tests import heldout_scenes as H

PIECES = H.make_pieces(70, seed=7)


@pytest.mark.parametrize("camera,mode,fmt,wrap", [("height-map", "30fps", "stream", True),
                                                  ("height-map", "abutting", "png", False),
                                                  ("pinhole", "abutting", "npy", True)])
def test_heldout_scene_through_flexsort_fuse(tmp_path, camera, mode, fmt, wrap):
    enc0 = 2 ** 31 - 3000 if wrap else 0  # the signed 32-bit count wraps within the scene
    frames, nir = H.write_scene(tmp_path, PIECES, camera, mode, fmt, enc0, seed=3)
    records, err = H.fuse(frames, nir, H.config_file(tmp_path, camera))
    assert "Traceback" not in err and not [line for line in err.splitlines() if not line.startswith("{")], err
    res = H.score(PIECES, records, enc0)
    assert res.gangue > 25 and {"single", "valley", "step"} <= set(res.by_kind)
    assert res.fused >= 0.95 * res.gangue, (res.line(), res.failed)
    p95 = res.p95()
    bound = 0.05 if camera == "height-map" else 0.10  # (pinhole: the far side of tall pieces is hidden)
    assert (p95[:3] <= bound).all() and (p95[3:] <= 0.005).all(), res.line()
    assert np.isfinite(res.errors).all()
