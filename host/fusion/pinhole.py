"""Pinhole depth cameras: range frames back-projected to belt points, binned on a belt grid.

A real depth camera (RealSense, Orbbec, Azure Kinect, industrial ToF) delivers, per pixel,
the distance along its optical axis (16-bit mm; 0 or NaN: no reading) through a pinhole lens.
Every valid pixel is back-projected to a point on the belt (x along, y across) and its height
above the belt plane; the points of material are binned on a belt-fixed grid of
`pixel_along_m` × `pixel_across_m` (the highest point per cell), and that grid is what the
segmenter measures: boxes, heights and centres come from the metric points, not from a fixed
pixel size (under a camera 1 m above the belt the top of a 150 mm piece is magnified 15 %).

Camera frame (canonical layout, after `transpose`/`flip_*`): rows along the belt, columns
across. Untilted, the optical axis points straight down; `tilt_along_deg` turns it downstream
(about the across-belt axis), then `tilt_across_deg` towards the belt's right edge (about the
along-belt axis). The optical centre is at (`offset_m`, `across_origin_m`, `height_m`).

The view (the grid's extent) is the belt region seen whole at every height up to
`full_view_height_m`: a piece inside it is seen from above whatever its height, so the
mosaic can take each belt row from the first frame that saw it, as for a height map. The
side of a piece facing away from the camera is hidden (and the belt behind it): the further
off the optical axis, the more of its footprint. With overlapping frames (a frame every few
centimetres) `view_along_m` narrows the view to a strip under the optical centre, so that
every belt row is taken from a frame that sees it from nearly straight above.
"""
from __future__ import annotations

import math

import numpy as np

from host.fusion.camera import DepthCamera, FrameError, check_frame


def rotation(tilt_along_deg: float, tilt_across_deg: float) -> np.ndarray:
    """Belt-frame (x downstream, y across, z up) rotation of the camera: first the optical axis
    turned downstream by tilt_along, then towards +y by tilt_across."""
    a, b = math.radians(tilt_along_deg), math.radians(tilt_across_deg)
    ry = np.array([[math.cos(a), 0.0, -math.sin(a)], [0.0, 1.0, 0.0], [math.sin(a), 0.0, math.cos(a)]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(b), -math.sin(b)], [0.0, math.sin(b), math.cos(b)]])
    return rx @ ry


def canonical_intrinsics(cam: DepthCamera) -> tuple[float, float, float, float]:
    """(f_row, c_row, f_col, c_col): the intrinsics in the canonical layout (rows along the belt)."""
    if cam.transpose:  # the raw frame's columns run along the belt
        f_row, c_row, f_col, c_col = cam.fx_px, cam.cx_px, cam.fy_px, cam.cy_px
    else:
        f_row, c_row, f_col, c_col = cam.fy_px, cam.cy_px, cam.fx_px, cam.cx_px
    if cam.flip_along:
        c_row = cam.rows - 1 - c_row
    if cam.flip_across:
        c_col = cam.cols - 1 - c_col
    return f_row, c_row, f_col, c_col


def rays(cam: DepthCamera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kx, ky, kz) per canonical pixel: the point of a reading d (m along the optical axis) is
    the optical centre + d·(kx, ky, kz) in belt coordinates (float64)."""
    f_row, c_row, f_col, c_col = canonical_intrinsics(cam)
    r = (np.arange(cam.rows, dtype=np.float64) - c_row) / f_row
    c = (np.arange(cam.cols, dtype=np.float64) - c_col) / f_col
    m = rotation(cam.tilt_along_deg, cam.tilt_across_deg)
    # the untilted camera: row direction +x, column direction +y, optical axis -z
    k = [m[i, 0] * r[:, None] + m[i, 1] * c[None, :] - m[i, 2] for i in range(3)]
    return k[0], k[1], k[2]


def project(cam: DepthCamera, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Belt points → (canonical row, canonical column, reading d along the optical axis)."""
    f_row, c_row, f_col, c_col = canonical_intrinsics(cam)
    m = rotation(cam.tilt_along_deg, cam.tilt_across_deg)
    p = np.stack([np.asarray(x, float) - cam.offset_m, np.asarray(y, float) - cam.across_origin_m,
                  np.asarray(z, float) - cam.height_m])
    q = np.tensordot(m.T, p, axes=1)  # camera axes: row, column, -optical
    d = -q[2]
    return c_row + f_row * q[0] / d, c_col + f_col * q[1] / d, d


class PinholeView:
    """Range frames of a pinhole camera → height maps on the belt grid (`grid`, a height-map
    DepthCamera of the view: metres, level belt) for the segmenter."""

    def __init__(self, cam: DepthCamera) -> None:
        self.cam = cam
        kx, ky, kz = rays(cam)
        if (kz >= 0).any():
            raise ValueError("depth_camera: the pinhole view reaches the horizon (reduce the tilt)")
        self._kx, self._ky, self._kz = (k.astype(np.float32) for k in (kx, ky, kz))
        h, hf = cam.height_m, min(cam.full_view_height_m, 0.9 * cam.height_m)
        xs, ys = [], []
        for z in (0.0, hf):  # where the border pixels' rays meet the belt and the full-view height
            t = (z - h) / kz
            xs.append(cam.offset_m + t * kx)
            ys.append(cam.across_origin_m + t * ky)
        x_lo = max(float(x[0].max()) for x in xs)
        x_hi = min(float(x[-1].min()) for x in xs)
        y_lo = max(float(y[:, 0].max()) for y in ys)
        y_hi = min(float(y[:, -1].min()) for y in ys)
        if cam.view_along_m is not None:  # a strip across the belt under the optical centre
            x_lo = max(x_lo, cam.offset_m - cam.view_along_m / 2)
            x_hi = min(x_hi, cam.offset_m + cam.view_along_m / 2)
        pa, pc = cam.pixel_along_m, cam.pixel_across_m
        rows, cols = int((x_hi - x_lo) / pa), int((y_hi - y_lo) / pc)
        if rows < 8 or cols < 8:
            raise ValueError(f"depth_camera: the pinhole view covers {rows} x {cols} grid cells of the belt "
                             "(check the intrinsics, height_m, full_view_height_m and pixel_*_m)")
        self.grid = DepthCamera(rows, cols, pa, pc, x_lo + rows * pa / 2, y_lo, False, False, False, 1.0, 0.0,
                                0.0, 0.0, cam.min_height_m, cam.max_height_m, cam.max_invalid_fraction,
                                cam.max_gap_rows, cam.pulses_per_m)
        self._y_lo = np.float32(y_lo)

    def heights(self, frame: object, encoder: int) -> tuple[np.ndarray, int]:
        """One range frame (raw layout, unwrapped encoder at capture) → (the grid's height map,
        float32 m, highest point per cell, 0 where none; the number of pixels without a valid
        reading). FrameError for a frame of the wrong shape or with too many invalid pixels."""
        cam, g = self.cam, self.grid
        check_frame(cam, frame)
        assert isinstance(frame, np.ndarray)
        d = np.multiply(cam.canonical(frame), np.float32(cam.unit_m), dtype=np.float32, casting="unsafe")
        h = d * self._kz
        h += np.float32(cam.height_m)
        lim = np.float32(cam.max_height_m)
        with np.errstate(invalid="ignore"):
            ok = (d > 0) & (h <= lim) & (h >= -lim)  # False for NaN
            n_bad = int(ok.size - np.count_nonzero(ok))
            if n_bad > cam.max_invalid_fraction * ok.size:
                raise FrameError(f"{n_bad} of {ok.size} pixels have no valid range (0, NaN or out of range; "
                                 f"more than depth_camera.max_invalid_fraction = {cam.max_invalid_fraction})")
            idx = np.flatnonzero(ok & (h > np.float32(cam.min_height_m)))
        out = np.zeros((g.rows, g.cols), dtype=np.float32)
        if len(idx) == 0:
            return out, n_bad
        dm = d.ravel()[idx]
        x = self._kx.ravel()[idx] * dm
        x += np.float32(cam.offset_m)
        y = self._ky.ravel()[idx] * dm
        y += np.float32(cam.across_origin_m) - self._y_lo
        # belt-fixed rows: belt row k = round(s / pixel_along), s = encoder/ppm − x; grid row = top − k
        top = g.top_row(encoder)
        s_row = encoder / (cam.pulses_per_m * g.pixel_along_m)
        i = top - np.rint(s_row - x.astype(np.float64) / g.pixel_along_m).astype(np.int64)
        j = np.floor(y / np.float32(g.pixel_across_m)).astype(np.int64)
        keep = (i >= 0) & (i < g.rows) & (j >= 0) & (j < g.cols)
        np.maximum.at(out.ravel(), (i * g.cols + j)[keep], h.ravel()[idx][keep])
        _fill_holes(out)
        return out, n_bad


def _fill_holes(z: np.ndarray) -> None:
    """Cells no point fell into between material cells on both sides (a row or a column): the
    lower of the two (where the surface is seen obliquely its points spread wider than a cell)."""
    hit = np.flatnonzero(z.any(axis=1))
    if len(hit) == 0:
        return
    r0, r1 = max(int(hit[0]) - 1, 0), min(int(hit[-1]) + 2, len(z))
    a = z[r0:r1]
    lr = np.zeros_like(a)
    np.minimum(a[:, :-2], a[:, 2:], out=lr[:, 1:-1])
    ud = np.zeros_like(a)
    np.minimum(a[:-2], a[2:], out=ud[1:-1])
    fill = np.maximum(lr, ud)
    np.copyto(a, fill, where=a == 0)
