"""Depth-camera geometry: the calibration of [depth_camera], a frame's layout and its heights.

A frame as the camera delivers it is brought to the canonical layout (rows along the belt,
row 0 upstream; columns across, column 0 on the left) by `DepthCamera.canonical`; its
readings become heights above the belt plane by `frame_heights`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from foundation.config import Config


class FrameError(ValueError):
    """A depth frame that cannot be used (shape, dtype, invalid pixels, order)."""


@dataclass(frozen=True)
class DepthCamera:
    """Calibration of the depth camera, from [depth_camera] and the encoder scale."""

    rows: int
    cols: int
    pixel_along_m: float
    pixel_across_m: float
    offset_m: float
    across_origin_m: float
    transpose: bool
    flip_along: bool
    flip_across: bool
    unit_m: float
    belt_level_m: float
    belt_slope_along: float
    belt_slope_across: float
    min_height_m: float
    max_height_m: float
    max_invalid_fraction: float
    max_gap_rows: int
    pulses_per_m: float
    model: str = "height-map"  # or "pinhole": readings are ranges along the optical axis
    fx_px: float = 533.3333  # pinhole intrinsics, in the frame as delivered (raw layout)
    fy_px: float = 533.3333
    cx_px: float = 319.5
    cy_px: float = 239.5
    height_m: float = 1.0  # optical centre above the belt plane
    tilt_along_deg: float = 0.0  # optical axis turned downstream (about the across-belt axis)
    tilt_across_deg: float = 0.0  # optical axis turned towards the belt's right edge (about the along axis)
    full_view_height_m: float = 0.25  # pinhole: the view is the belt region seen whole up to this height
    view_along_m: float | None = None  # pinhole: the view's length along the belt (None: all it sees whole)

    @classmethod
    def from_config(cls, cfg: Config) -> "DepthCamera":
        d = cfg.depth_camera
        return cls(d.rows, d.cols, d.pixel_along_m, d.pixel_across_m, d.offset_m, d.across_origin_m,
                   d.transpose, d.flip_along, d.flip_across, d.unit_m, d.belt_level_m, d.belt_slope_along,
                   d.belt_slope_across, d.min_height_m, d.max_height_m, d.max_invalid_fraction,
                   d.max_gap_rows, cfg.encoder.pulses_per_m, d.model, d.fx_px, d.fy_px, d.cx_px, d.cy_px,
                   d.height_m, d.tilt_along_deg, d.tilt_across_deg, d.full_view_height_m, d.view_along_m)

    @property
    def pinhole(self) -> bool:
        return self.model == "pinhole"

    @property
    def length_m(self) -> float:
        """Length of the view along the belt (m)."""
        return self.rows * self.pixel_along_m

    @property
    def upstream_edge_m(self) -> float:
        """x of the view's upstream edge (canonical row 0's outer edge), downstream of the NIR line."""
        return self.offset_m - self.length_m / 2

    @property
    def raw_shape(self) -> tuple[int, int]:
        """Shape of a frame as the camera delivers it."""
        return (self.cols, self.rows) if self.transpose else (self.rows, self.cols)

    def row_x(self) -> np.ndarray:
        """x (m, downstream of the NIR line) of each canonical row's centre."""
        return self.upstream_edge_m + (np.arange(self.rows) + 0.5) * self.pixel_along_m

    def col_y(self) -> np.ndarray:
        """y (m, from the belt's left edge) of each canonical column's centre."""
        return self.across_origin_m + (np.arange(self.cols) + 0.5) * self.pixel_across_m

    def canonical(self, raw: np.ndarray) -> np.ndarray:
        """View of a raw frame with rows along the belt (row 0 upstream) and columns left→right."""
        a = raw.T if self.transpose else raw
        if self.flip_along:
            a = a[::-1]
        if self.flip_across:
            a = a[:, ::-1]
        return a

    def raw(self, canonical: np.ndarray) -> np.ndarray:
        """Inverse of `canonical`: a canonical array laid out as the camera delivers it."""
        a = canonical
        if self.flip_across:
            a = a[:, ::-1]
        if self.flip_along:
            a = a[::-1]
        return a.T if self.transpose else a

    def plane_m(self) -> np.ndarray | float:
        """Reading of the bare belt (m) per canonical pixel (a scalar when the plane is level)."""
        if self.belt_slope_along == 0 and self.belt_slope_across == 0:
            return self.belt_level_m
        dx = self.row_x() - self.offset_m
        dy = self.col_y() - (self.across_origin_m + self.cols * self.pixel_across_m / 2)
        return (self.belt_level_m + self.belt_slope_along * dx[:, None]
                + self.belt_slope_across * dy[None, :]).astype(np.float32)

    def top_row(self, encoder: int) -> int:
        """Belt row of canonical row 0 (the view's upstream edge) at this encoder count."""
        p = self.pixel_along_m
        return int(round(encoder / (self.pulses_per_m * p) - self.upstream_edge_m / p - 0.5))



def check_frame(cam: DepthCamera, frame: object) -> np.ndarray:
    """`frame` itself (typed as the array it was checked to be); FrameError unless it is a 2-D
    numeric array of the camera's raw shape."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"not an array (got {type(frame).__name__})")
    if frame.ndim != 2 or frame.shape != cam.raw_shape:
        raise FrameError(f"shape {tuple(frame.shape)}, expected {cam.raw_shape}")
    if frame.dtype.kind not in "uif" or frame.dtype.itemsize > 8:
        raise FrameError(f"dtype {frame.dtype}, expected an unsigned, signed or float array")
    return frame


def frame_heights(cam: DepthCamera, frame: object, plane: np.ndarray | float,
                  rows: slice = slice(None), reverse: bool = False) -> tuple[np.ndarray, int]:
    """Heights above the belt plane (float32 m, canonical layout) of `rows` of a raw frame, and
    the number of invalid pixels (set to 0); FrameError when the frame is unusable.
    `reverse`: the rows in reverse order (as the mosaic stores them)."""
    raw = check_frame(cam, frame)
    canon = cam.canonical(raw)[rows]
    if reverse:
        canon = canon[::-1]
    z = np.multiply(canon, np.float32(cam.unit_m), dtype=np.float32, casting="unsafe")
    if not isinstance(plane, np.ndarray):  # a level plane (plane_m gives a scalar)
        if plane:
            z -= np.float32(plane)
    else:
        z -= plane[rows][::-1] if reverse else plane[rows]
    lim = np.float32(cam.max_height_m)
    if z.min() >= -lim and z.max() <= lim:  # the usual frame: two reductions (False for a NaN)
        return z, 0
    ok = (z <= lim) & (z >= -lim)  # False for NaN too
    n_bad = int(ok.size - np.count_nonzero(ok))
    if n_bad > cam.max_invalid_fraction * ok.size:
        what = "NaN or out-of-range" if raw.dtype.kind == "f" else "out-of-range"
        raise FrameError(f"{n_bad} of {ok.size} pixels are {what} "
                         f"(more than depth_camera.max_invalid_fraction = {cam.max_invalid_fraction})")
    z[~ok] = 0.0
    return z, n_bad



def material_threshold(cam: DepthCamera, plane: np.ndarray | float) -> np.ndarray:
    """The least raw reading (float32; per canonical pixel for a tilted plane) whose height,
    computed as frame_heights does (float32 count × unit − plane), exceeds min_height_m: a
    raw frame thresholded against it gives exactly the mask of its heights."""
    u, mh = np.float32(cam.unit_m), np.float32(cam.min_height_m)
    p = plane if isinstance(plane, np.ndarray) else np.float32(plane)

    def height(t: np.ndarray) -> np.ndarray:
        return t * u - p

    t = np.asarray((mh + p) / u, dtype=np.float32)
    for _ in range(64):  # a few ulps at most
        over = height(t) > mh
        below = height(np.nextafter(t, np.float32(-np.inf))) > mh  # a smaller reading is material too
        if not below.any() and over.all():
            break
        t = np.where(below, np.nextafter(t, np.float32(-np.inf)), np.where(over, t, np.nextafter(t, np.float32(np.inf))))
    return t.astype(np.float32)


