"""Config keys of the vision fusion: [depth_camera] calibration and [fusion] policy.

Belt coordinates (SI): `x` along the belt, downstream from the NIR camera's view line;
`y` across the belt from its left edge. A depth frame's rows run along the belt and its
columns across (see `transpose`, `flip_along`, `flip_across` for other mountings).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from foundation.errors import ConfigError
from foundation.config import Config, fraction, key, non_negative, one_of, positive, section, validator

POLICIES = ("nir-authoritative", "both-agree")
CAMERA_MODELS = ("height-map", "pinhole")

if TYPE_CHECKING:
    from host.fusion.camera import DepthCamera as CameraGeometry


def _tilt(v: float) -> str | None:
    return None if -60 <= v <= 60 else "must be within [-60, 60] degrees"


def _percentile(v: float) -> str | None:
    return None if 50 <= v <= 100 else "must be within [50, 100]"


def _pixels(v: int) -> str | None:
    return None if 8 <= v <= 16384 else "must be within [8, 16384] pixels"


@section("depth_camera")
class DepthCamera:
    """[depth_camera]"""

    rows: int = key(480, "frame rows (along the belt); a frame of another shape is rejected", _pixels)
    cols: int = key(640, "frame columns (across the belt)", _pixels)
    pixel_along_m: float = key(0.001875, "pixel size along the belt on the belt plane (m)", positive)
    pixel_across_m: float = key(0.001875, "pixel size across the belt on the belt plane (m)", positive)
    offset_m: float = key(0.55, "belt travel from the NIR camera's view line to the centre row of the depth view (pinhole: to the "
        "optical centre) (m, downstream positive); "
        "the depth view's distance to the discharge is geometry.camera_to_discharge_m minus this")
    across_origin_m: float = key(0.0, "across-belt position of the outer edge of frame column 0 (pinhole: of the optical centre), "
        "from the belt's left edge (m)")
    transpose: bool = key(False, "frame columns run along the belt (rows across) instead of rows")
    flip_along: bool = key(False, "frame row 0 is the downstream edge of the view (default: the upstream edge)")
    flip_across: bool = key(False, "frame column 0 is at the belt's right edge (default: left edge)")
    unit_m: float = key(0.001, "metres per frame count (16-bit PNG and .npy in mm: 0.001)", positive)
    belt_level_m: float = key(0.0, "belt plane: frame reading of the bare belt at the view centre (m)")
    belt_slope_along: float = key(0.0, "belt plane tilt: reading change per metre along the belt (m/m)")
    belt_slope_across: float = key(0.0, "belt plane tilt: reading change per metre across the belt (m/m)")
    min_height_m: float = key(0.005, "height above the belt plane from which a pixel counts as material (m); set above ~4x the depth noise", positive)
    max_height_m: float = key(0.40, "a pixel reading higher than this above the belt is invalid (m)", positive)
    max_invalid_fraction: float = key(0.05, "a frame with a larger share of invalid pixels (NaN, inf, out of range) is skipped; fewer are read as bare belt", fraction)
    max_gap_rows: int = key(2, "a coverage gap between frames up to this many rows is filled from the last row; a larger one is a dropped frame", lambda v: None if v >= 0 else "must be >= 0")
    model: str = key("height-map",
        "height-map: frames are heights on a fixed pixel grid (pixel_along_m × pixel_across_m); pinhole: frames are "
        "ranges along the optical axis through a pinhole lens (fx_px, fy_px, cx_px, cy_px, height_m, tilt_*), "
        "back-projected to the belt; 0 or NaN is no reading", one_of(*CAMERA_MODELS))
    fx_px: float = key(533.3333, "pinhole: focal length along the frame's columns (pixels, raw layout)", positive)
    fy_px: float = key(533.3333, "pinhole: focal length along the frame's rows (pixels, raw layout)", positive)
    cx_px: float = key(319.5, "pinhole: principal point, column (pixels from the centre of column 0, raw layout)")
    cy_px: float = key(239.5, "pinhole: principal point, row (pixels from the centre of row 0, raw layout)")
    height_m: float = key(1.0, "pinhole: optical centre above the belt plane (m); offset_m and across_origin_m place it on the belt",
        positive)
    tilt_along_deg: float = key(0.0, "pinhole: optical axis turned from straight down towards downstream, about the across-belt axis "
        "(degrees)", _tilt)
    tilt_across_deg: float = key(0.0, "pinhole: optical axis turned from straight down towards the belt's right edge, about the "
        "along-belt axis (degrees)", _tilt)
    full_view_height_m: float = key(0.25, "pinhole: the depth view is the belt region the camera sees whole up to this height above "
        "the belt (m); pixel_along_m × pixel_across_m is then the grid the points are measured on", positive)
    view_along_m: float | None = key(None, "pinhole: length along the belt of the view, a strip centred under the optical centre (m); "
        "unset: all the camera sees whole. With frames a few cm apart a short strip sees every belt row from nearly straight above",
        positive)


@section("fusion")
class Fusion:
    """[fusion]"""

    policy: str = key("nir-authoritative", "nir-authoritative: NIR gangue is planned even without depth (from the NIR box, flagged); "
        "both-agree: a gangue is planned only when the depth camera saw it too", one_of(*POLICIES))
    min_piece_area_m2: float = key(0.0004, "blobs with a smaller area on the belt are specks and ignored (m²)", positive)
    height_percentile: float = key(98.0, "piece height h = this percentile of its heights, averaged over 2x2 pixel blocks against noise", _percentile)
    split_depth_m: float = key(0.003, "touching pieces are split where the height dips at least this far below the lower of two peaks (m)", positive)
    split_step_m: float = key(0.008, "touching pieces are also split along a step: where the height rises at least this much "
        "from one pixel to the next inside a blob (a low piece against a taller one) (m)", positive)
    peak_spacing_m: float = key(0.03, "height peaks closer than half this are one piece's (m)", positive)
    gate_m: float = key(0.04, "largest centre distance at which a NIR detection and a depth piece can match (m)", positive)
    size_weight: float = key(0.25, "weight of the box-size difference (|Δa|+|Δb|) in the matching cost", non_negative)
    nir_wait_m: float = key(0.15, "a NIR detection arrives at the latest when its piece's centre is this far past the NIR view line (m); the fuser waits longer while it sees the NIR lag more (its last 64 detections' largest lag + 0.02 m, at most decide_by_m − gate_m)", non_negative)
    decide_by_m: float | None = key(None, "every detection is decided (fused or planned alone) at the latest when its centre is this far past the NIR "
        "view line (m); unset: material.max_size_m/2 + 0.05 m past the depth view's downstream edge (or past "
        "nir_wait_m + gate_m, if later), at most geometry.camera_to_discharge_m − 0.05 m", positive)
    nir_only_h_ratio: float = key(0.5, "height assumed for a gangue planned from NIR alone, as a share of min(a, b)", positive)
    emit_coal: bool = key(True, "also emit coal detections (the planner answers them with no plan)")


def view_camera(cfg: Config) -> "CameraGeometry":
    """The view the segmenter measures: the camera itself, or a pinhole camera's belt grid."""
    from host.fusion.camera import DepthCamera as CameraGeometry
    from host.fusion.pinhole import PinholeView

    cam = CameraGeometry.from_config(cfg)
    if not cam.pinhole:
        return cam
    try:
        return PinholeView(cam).grid
    except ValueError as e:
        raise ConfigError(str(e)) from None


def view_end_m(cfg: Config) -> float:
    """x of the depth view's downstream edge (m past the NIR line): offset_m + rows·pixel_along_m/2
    for a height map."""
    cam = view_camera(cfg)
    return cam.upstream_edge_m + cam.length_m


def decide_by_m(cfg: Config) -> float:
    """The effective fusion.decide_by_m (its default follows the depth view and the discharge)."""
    if cfg.fusion.decide_by_m is not None:
        return cfg.fusion.decide_by_m
    view_end = view_end_m(cfg)
    latest = max(view_end, cfg.fusion.nir_wait_m + cfg.fusion.gate_m)
    return min(latest + cfg.material.max_size_m / 2 + 0.05, cfg.geometry.camera_to_discharge_m - 0.05)


@validator
def _check_fusion(cfg: Config) -> None:
    """Cross-key checks: a deadline set by hand lies beyond the depth view and before the
    discharge, after the NIR wait; the height thresholds are ordered."""
    f, d = cfg.fusion, cfg.depth_camera
    if d.min_height_m >= d.max_height_m:
        raise ConfigError(f"depth_camera.min_height_m: {d.min_height_m} m must be less than "
                          f"depth_camera.max_height_m ({d.max_height_m} m)")
    if d.model == "pinhole":
        view_camera(cfg)  # (a ConfigError when the view does not cover the belt)
    if f.decide_by_m is None:
        return
    if f.decide_by_m >= cfg.geometry.camera_to_discharge_m:
        raise ConfigError(f"fusion.decide_by_m: {f.decide_by_m} m must be less than "
                          f"geometry.camera_to_discharge_m ({cfg.geometry.camera_to_discharge_m} m)")
    if f.nir_wait_m >= f.decide_by_m:
        raise ConfigError(f"fusion.nir_wait_m: {f.nir_wait_m} m must be less than fusion.decide_by_m ({f.decide_by_m} m)")
    view_end = view_end_m(cfg)
    if f.decide_by_m <= view_end:
        raise ConfigError(f"fusion.decide_by_m: {f.decide_by_m} m must lie beyond the depth view's downstream edge "
                          f"({view_end:.3f} m)")
