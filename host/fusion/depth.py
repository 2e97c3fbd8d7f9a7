"""Depth frames → pieces: frame checks, a belt-fixed mosaic, segmentation and splitting.

Each frame is a 2-D height map with the encoder count at its capture. Its rows are placed
into a mosaic in belt-fixed rows (the belt row `k` of a point is its belt-fixed position
`s = encoder/pulses_per_m − x` divided by the along-belt pixel size; later material has a
larger `s`). Every belt row is taken from the first frame that saw it, so overlapping
frames, abutting frames and frames at any rate all give one consistent mosaic, and a piece
cut by a frame edge is measured whole once the frame with its upstream end has arrived.

The cost of a frame is kept to what is on the belt: a frame is checked by its extremes and
thresholded on its raw counts into the mosaic's material mask; blobs are found on 2x2 and
8x8 blocks of the mask (`ndimage.label`), and heights are converted only in the blobs'
boxes. A blob still touching the newest row is carried to the next frame. For a complete
blob: box from its pixel extent, height as a high percentile of its smoothed heights; only
a blob that is not ellipse-like (second moments) is searched for several height peaks
(maxima at least `fusion.split_depth_m` above the saddle between them), and only a blob
with several peaks is split, by a marker watershed on height (skimage's flood) on block
minima, refined at full resolution where two pieces meet.
"""
from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy import ndimage
from skimage.segmentation import watershed

try:  # skimage's flood without its per-call checks and padding (~40 % of a small call)
    from skimage.segmentation._watershed_cy import watershed_raveled as _watershed_raveled
except ImportError:  # pragma: no cover - another skimage layout: use the public function
    _watershed_raveled = None

from foundation.config import Config

_EIGHT = np.ones((3, 3), dtype=bool)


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

    @classmethod
    def from_config(cls, cfg: Config) -> "DepthCamera":
        d = cfg.depth_camera
        return cls(d.rows, d.cols, d.pixel_along_m, d.pixel_across_m, d.offset_m, d.across_origin_m,
                   d.transpose, d.flip_along, d.flip_across, d.unit_m, d.belt_level_m, d.belt_slope_along,
                   d.belt_slope_across, d.min_height_m, d.max_height_m, d.max_invalid_fraction,
                   d.max_gap_rows, cfg.encoder.pulses_per_m)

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


@dataclass(frozen=True)
class SegmentParams:
    """Segmentation settings from [fusion] (pixel units derived from the camera)."""

    min_area_px: int
    percentile: float
    split_depth_m: float
    peak_window_px: int
    max_rows: int  # a blob longer than this is forced out of the carry band

    @classmethod
    def from_config(cls, cfg: Config, cam: DepthCamera) -> "SegmentParams":
        f = cfg.fusion
        px_area = cam.pixel_along_m * cam.pixel_across_m
        window = max(3, int(round(f.peak_spacing_m / min(cam.pixel_along_m, cam.pixel_across_m))) | 1)
        max_rows = int(np.ceil(2 * cfg.material.max_size_m / cam.pixel_along_m))
        return cls(max(1, int(round(f.min_piece_area_m2 / px_area))), f.height_percentile,
                   f.split_depth_m, window, max_rows)


@dataclass
class DepthPiece:
    """One piece measured by the depth camera (belt-fixed along position `s_m`)."""

    id: str
    s_m: float  # belt-fixed along position of the box centre: encoder/pulses_per_m − x
    y_m: float  # box centre across the belt, from its left edge
    a_m: float  # box side along the belt
    b_m: float  # box side across the belt
    h_m: float  # height (robust high percentile)
    area_m2: float
    encoder: int  # (unwrapped) encoder count of the frame that completed it
    frame: int  # sequence number of that frame
    flags: tuple[str, ...] = ()

    def x_at(self, encoder: int, pulses_per_m: float) -> float:
        """Centre along the belt (downstream of the NIR line) when the encoder reads `encoder`."""
        return encoder / pulses_per_m - self.s_m


@dataclass
class SegmentStats:
    frames: int = 0
    pieces: int = 0
    specks: int = 0
    splits: int = 0
    gaps: int = 0
    gap_rows: int = 0
    invalid_pixels: int = 0
    overlong: int = 0


def _check_frame(cam: DepthCamera, frame: object) -> None:
    """FrameError unless `frame` is a 2-D numeric array of the camera's raw shape."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"not an array (got {type(frame).__name__})")
    if frame.ndim != 2 or frame.shape != cam.raw_shape:
        raise FrameError(f"shape {tuple(frame.shape)}, expected {cam.raw_shape}")
    if frame.dtype.kind not in "uif" or frame.dtype.itemsize > 8:
        raise FrameError(f"dtype {frame.dtype}, expected an unsigned, signed or float array")


def frame_heights(cam: DepthCamera, frame: object, plane: np.ndarray | float,
                  rows: slice = slice(None), reverse: bool = False) -> tuple[np.ndarray, int]:
    """Heights above the belt plane (float32 m, canonical layout) of `rows` of a raw frame, and
    the number of invalid pixels (set to 0); FrameError when the frame is unusable.
    `reverse`: the rows in reverse order (as the mosaic stores them)."""
    _check_frame(cam, frame)
    canon = cam.canonical(frame)[rows]
    if reverse:
        canon = canon[::-1]
    z = np.multiply(canon, np.float32(cam.unit_m), dtype=np.float32, casting="unsafe")
    if np.isscalar(plane):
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
        what = "NaN or out-of-range" if frame.dtype.kind == "f" else "out-of-range"
        raise FrameError(f"{n_bad} of {ok.size} pixels are {what} "
                         f"(more than depth_camera.max_invalid_fraction = {cam.max_invalid_fraction})")
    z[~ok] = 0.0
    return z, n_bad


def _padded(a: np.ndarray, k: int, fill: float = 0) -> np.ndarray:
    """`a` padded with `fill` (0, False) to a multiple of `k` in both axes (itself when it is one)."""
    r, c = a.shape
    if r % k == 0 and c % k == 0:
        return a
    b = np.full((-(-r // k) * k, -(-c // k) * k), fill, dtype=a.dtype)  # (np.pad is slow on small arrays)
    b[:r, :c] = a
    return b


_WORD = {2: np.uint16, 4: np.uint32, 8: np.uint64}
_SPREAD = {2: 0x0101, 4: 0x01010101, 8: 0x0101010101010101}


def _any_blocks(a: np.ndarray, k: int = 2) -> np.ndarray:
    """k x k blocks of a bool array (k = 2, 4 or 8; odd edges padded with False): any set.
    Rows are OR-ed as whole contiguous rows, columns by reading k bools as one k-byte word."""
    a = _padded(a, k)
    rows = a[0::k] | a[1::k]
    for i in range(2, k):
        rows |= a[i::k]
    return rows.view(_WORD[k]) != 0


def _pool2(a: np.ndarray, how: str) -> np.ndarray:
    """2x2 blocks of `a`: "any", "sum", "min" or "max" (odd edges padded with 0/False, inf for "min")."""
    if how == "any":
        return _any_blocks(a, 2)
    a = _padded(a, 2, np.inf if how == "min" else 0)
    if how == "min":
        rows = np.minimum(a[0::2], a[1::2])
        return np.minimum(rows[:, 0::2], rows[:, 1::2])
    if how == "max":
        rows = np.maximum(a[0::2], a[1::2])
        return np.maximum(rows[:, 0::2], rows[:, 1::2])
    rows = a[0::2] + a[1::2]
    return rows[:, 0::2] + rows[:, 1::2]


def _up(a: np.ndarray, k: int, shape: tuple[int, int]) -> np.ndarray:
    """Each element of `a` repeated as a k x k block, cut to `shape`. (Bools: each byte times
    0x01..01 spreads it over a k-byte word; others: k² strided copies.)"""
    r, c = a.shape
    if a.dtype.itemsize == 1 and k in _WORD:  # bool, uint8: byte × 0x01..01 copies it k times
        wide = (a.view(np.uint8).astype(_WORD[k]) * _WORD[k](_SPREAD[k])).view(a.dtype)
        return np.repeat(wide, k, axis=0)[:shape[0], :shape[1]]
    out = np.empty((r * k, c * k), dtype=a.dtype)
    for i in range(k):
        for j in range(k):
            out[i::k, j::k] = a
    return out[:shape[0], :shape[1]]


def _smoothed_heights(z: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Heights of a piece with the noise averaged down: the means of its 2x2 pixel blocks that
    lie wholly on the piece (so a neighbour's wall does not bleed in); its pixels if it has
    too few whole blocks. (A block of an odd last row or column is never whole: dropped.)"""
    r, c = m.shape
    re, ce = r - r % 2, c - c % 2
    if re and ce:
        mr = m[0:re:2, :ce] & m[1:re:2, :ce]
        full = mr.view(np.uint16) == 0x0101
        if np.count_nonzero(full) >= 8:
            zr = z[0:re:2, :ce] + z[1:re:2, :ce]
            return (zr[:, 0::2] + zr[:, 1::2])[full] * np.float32(0.25)
    return z[m]


ELLIPSE_FILL = 0.975  # a blob at least this ellipse-like is taken for one piece without a peak search

_BASIS = np.stack([np.ones(16384), np.arange(16384.0), np.arange(16384.0) ** 2], axis=1)  # 1, i, i² per index


def _ellipse_fill(m: np.ndarray, area: int) -> float:
    """Area of a blob over the area of the ellipse with its second moments (1 for an ellipse,
    ~0.955 for a rectangle, ~0.9 for two touching pieces): the cheap test for one piece.
    The moments in two small matrix products: [1 r r²]ᵀ · mask · [1 c c²]."""
    r, c = m.shape
    t = _BASIS[:r].T @ (m.astype(np.float64) @ _BASIS[:c])
    n = t[0, 0]
    mr, mc = t[1, 0] / n, t[0, 1] / n
    srr = t[2, 0] / n - mr * mr
    scc = t[0, 2] / n - mc * mc
    src = t[1, 1] / n - mr * mc
    det = srr * scc - src * src + 1.0 / 144  # + pixel-size term: (1/12)² for a pixel's own spread
    return float(area / (4 * np.pi * np.sqrt(max(det, 1e-12))))


def _window_max(a: np.ndarray, w: int) -> np.ndarray:
    """Maximum over the w x w window centred on each element (w odd; 0 beyond the edges: as
    ndimage.maximum_filter(mode="constant") for a ≥ 0), by doubling window widths per axis."""
    h = w // 2
    r, c = a.shape
    p = np.zeros((r + 2 * h, c + 2 * h), dtype=a.dtype)
    p[h:h + r, h:h + c] = a
    for axis, n in ((0, r), (1, c)):
        cur, cw = p, 1  # cur[i] = max of p[i : i + cw] along the axis
        while 2 * cw <= w:
            cur = np.maximum(_take(cur, axis, 0, cur.shape[axis] - cw), _take(cur, axis, cw, cur.shape[axis] - cw))
            cw *= 2
        p = _take(cur, axis, 0, n) if cw == w else np.maximum(_take(cur, axis, 0, n), _take(cur, axis, w - cw, n))
    return p


def _take(a: np.ndarray, axis: int, start: int, length: int) -> np.ndarray:
    return a[start:start + length] if axis == 0 else a[:, start:start + length]


def _dilate8(a: np.ndarray) -> np.ndarray:
    """Binary dilation by one pixel, 8-connected (cheaper than ndimage's for small arrays)."""
    out = a.copy()
    out[1:] |= a[:-1]
    out[:-1] |= a[1:]
    col = out.copy()
    out[:, 1:] |= col[:, :-1]
    out[:, :-1] |= col[:, 1:]
    return out


def _flood(image: np.ndarray, markers: np.ndarray, mask: np.ndarray, cores: bool = False) -> np.ndarray:
    """Marker watershed of `image` (4-connected, lowest first) inside `mask`; int32 labels.

    `cores`: `markers` are whole regions already decided (not single seeds); only their
    pixels next to an undecided one are queued, so the flood costs by the undecided pixels."""
    if _watershed_raveled is None:
        return watershed(image, markers, mask=mask).astype(np.int32)
    r, c = image.shape
    im = np.zeros((r + 2, c + 2))
    im[1:-1, 1:-1] = image
    mm = np.zeros((r + 2, c + 2), dtype=np.int8)
    mm[1:-1, 1:-1] = mask
    out = np.zeros((r + 2, c + 2), dtype=np.int32)
    out[1:-1, 1:-1] = np.where(mask, markers, 0)
    if cores:
        free = (mm != 0) & (out == 0)
        near = free[:-2, 1:-1] | free[2:, 1:-1] | free[1:-1, :-2] | free[1:-1, 2:]
        seeds = np.zeros_like(free)
        seeds[1:-1, 1:-1] = near & (out[1:-1, 1:-1] != 0)
        locs = np.flatnonzero(seeds)
    else:
        locs = np.flatnonzero(out)
    try:
        _watershed_raveled(im.ravel(), locs.astype(np.intp),
                           np.array([-(c + 2), -1, 1, c + 2], dtype=np.intp), mm.ravel(),
                           np.array([c + 2, 1], dtype=np.intp), 0.0, out.ravel(), False)
    except (TypeError, ValueError):  # pragma: no cover - its signature changed
        return watershed(image, markers, mask=mask).astype(np.int32)
    return out[1:-1, 1:-1]


def _crop2(sl: tuple[slice, slice], m: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray]:
    """`_crop` for a mask spread from 2x2 blocks over its box: each edge row and column of
    blocks holds a pixel, so the box shrinks by at most one pixel on each side."""
    r0 = 0 if m[0].any() else 1
    r1 = len(m) if m[-1].any() else len(m) - 1
    c0 = 0 if m[:, 0].any() else 1
    c1 = m.shape[1] if m[:, -1].any() else m.shape[1] - 1
    return ((slice(sl[0].start + r0, sl[0].start + r1), slice(sl[1].start + c0, sl[1].start + c1)),
            m[r0:r1, c0:c1])


def _crop(sl: tuple[slice, slice], m: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray]:
    """Shrink a slice (and its mask) to the mask's bounding box."""
    ra, ca = m.any(axis=1), m.any(axis=0)
    r0, r1 = int(ra.argmax()), len(ra) - int(ra[::-1].argmax())
    c0, c1 = int(ca.argmax()), len(ca) - int(ca[::-1].argmax())
    return ((slice(sl[0].start + r0, sl[0].start + r1), slice(sl[1].start + c0, sl[1].start + c1)),
            m[r0:r1, c0:c1])


def _material_threshold(cam: DepthCamera, plane: np.ndarray | float) -> np.ndarray:
    """The least raw reading (float32; per canonical pixel for a tilted plane) whose height,
    computed as frame_heights does (float32 count × unit − plane), exceeds min_height_m: a
    raw frame thresholded against it gives exactly the mask of its heights."""
    u, mh = np.float32(cam.unit_m), np.float32(cam.min_height_m)
    p = np.float32(plane) if np.isscalar(plane) else plane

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


class DepthSegmenter:
    """Streaming depth segmentation: `feed(frame, encoder)` → pieces completed by that frame.

    `encoder` must be unwrapped (monotone int); order and repeats are checked here.
    `frontier_s` (m): every piece whose centre has a belt-fixed position below it is out.

    The mosaic is two row buffers: the material mask (a frame's rows thresholded on arrival)
    and the heights, which are written only where material is (the boxes of the blobs found
    on the mask) and read only under the mask: most of a belt is bare, and a frame's heights
    would cost more to store than to segment.
    """

    def __init__(self, cam: DepthCamera, params: SegmentParams) -> None:
        self.cam = cam
        self.p = params
        self.stats = SegmentStats()
        self._plane = cam.plane_m()
        if np.isscalar(self._plane):
            self._plane_lo = self._plane_hi = np.float32(self._plane)
        else:
            self._plane_lo, self._plane_hi = self._plane.min(), self._plane.max()
        self._raw_thr = _material_threshold(cam, self._plane)
        self._thresholds: dict[np.dtype, np.ndarray] = {}
        cap = 3 * cam.rows + params.max_rows + 16
        self._buf = np.zeros((cap, cam.cols), dtype=np.float32)  # heights (valid under the mask)
        self._mbuf = np.zeros((cap + 8, -(-cam.cols // 8) * 8), dtype=bool)  # material (False-padded)
        self._valid = np.ones(cap, dtype=bool)  # False for a row of a coverage gap
        self._base = 0  # belt row of _buf[0]
        self._start = 0  # first belt row not yet segmented (or carried)
        self._hi: int | None = None  # newest belt row written
        self._last_encoder: int | None = None
        self._next_id = 0
        self._pending: tuple[int, int, Callable[[int, int, int, int, np.ndarray], None]] | None = None

    # -- geometry ---------------------------------------------------------------------
    @property
    def frontier_s(self) -> float:
        if self._hi is None:
            return -np.inf
        return self._start * self.cam.pixel_along_m

    def _s_of_row(self, k: float) -> float:
        return k * self.cam.pixel_along_m

    # -- mosaic -----------------------------------------------------------------------
    def _reset(self, first_row: int, gap_below: bool) -> None:
        """Empty mosaic whose first live row is `first_row` (row first_row−1 invalid after a gap)."""
        self._base = first_row - 1
        self._mbuf[:] = False
        self._valid[:] = True
        self._valid[0] = not gap_below
        self._start = first_row
        self._hi = first_row - 1

    def _ensure(self, top: int) -> None:
        """Room in the buffer for belt rows up to `top`, keeping rows from `_start` (and `_hi`)."""
        if top - self._base + 1 <= len(self._buf):
            return
        keep_from = min(self._start, self._hi)
        n_keep = self._hi - keep_from + 1
        cap = max(len(self._buf), top - keep_from + 1 + 16)
        i0 = keep_from - self._base
        if cap > len(self._buf):
            buf = np.zeros((cap, self.cam.cols), dtype=np.float32)
            mbuf = np.zeros((cap + 8, self._mbuf.shape[1]), dtype=bool)
            valid = np.ones(cap, dtype=bool)
            buf[:n_keep] = self._buf[i0:i0 + n_keep]
            mbuf[:n_keep] = self._mbuf[i0:i0 + n_keep]
            valid[:n_keep] = self._valid[i0:i0 + n_keep]
            self._buf, self._mbuf, self._valid = buf, mbuf, valid
        else:
            self._buf[:n_keep] = self._buf[i0:i0 + n_keep]  # (numpy buffers overlapping copies)
            self._mbuf[:n_keep] = self._mbuf[i0:i0 + n_keep]
            self._valid[:n_keep] = self._valid[i0:i0 + n_keep]
            # rows past n_keep are written (frame rows or gap fill) before they are read
        self._base = keep_from

    def _intake(self, frame: np.ndarray, n_new: int, top: int, mask: np.ndarray
                ) -> tuple[Callable[[int, int, int, int, np.ndarray], None], int]:
        """Check the first `n_new` canonical rows of a frame and write their material mask into
        `mask` (mosaic order: reversed) → (a function writing the heights of belt rows
        [k0, k1) × columns [c0, c1) of this frame into an array, the invalid pixel count).

        The usual frame is checked by its extremes alone (two reductions) and thresholded on
        its raw counts; one with invalid pixels is converted whole (invalid pixels → 0)."""
        cam = self.cam
        canon = cam.canonical(frame)
        rows = canon[:n_new]
        u = np.float32(cam.unit_m)
        lim = np.float32(cam.max_height_m)
        lo, hi = rows.min(), rows.max()
        if (np.float32(lo) * u - self._plane_hi >= -lim) and (np.float32(hi) * u - self._plane_lo <= lim):
            thr = self._threshold_for(rows.dtype)
            np.greater_equal(rows[::-1], thr if thr.ndim == 0 else thr[:n_new][::-1], out=mask)
            plane = self._plane

            def heights(k0: int, k1: int, c0: int, c1: int, out: np.ndarray) -> None:
                i0, i1 = top - k1 + 1, top - k0 + 1  # canonical rows, reversed below
                np.multiply(canon[i0:i1, c0:c1][::-1], u, out=out, dtype=np.float32, casting="unsafe")
                if np.isscalar(plane):
                    if plane:
                        out -= np.float32(plane)
                else:
                    out -= plane[i0:i1, c0:c1][::-1]
            return heights, 0
        z, n_bad = frame_heights(cam, frame, self._plane, slice(0, n_new), reverse=True)
        np.greater(z, cam.min_height_m, out=mask)
        k_lo = top - n_new + 1

        def stored(k0: int, k1: int, c0: int, c1: int, out: np.ndarray) -> None:
            out[...] = z[k0 - k_lo:k1 - k_lo, c0:c1]
        return stored, n_bad

    def _threshold_for(self, dtype: np.dtype) -> np.ndarray:
        """The material threshold in a frame's own dtype where that is exact (integer counts:
        the least material count; comparing in the frame's type is cheaper than in float)."""
        thr = self._thresholds.get(dtype)
        if thr is None:
            thr = self._raw_thr
            if dtype.kind in "ui":
                info = np.iinfo(dtype)
                least = np.ceil(thr.astype(np.float64))
                if least.min() >= info.min and least.max() <= info.max:  # (else: compare in float)
                    thr = least.astype(dtype)
            self._thresholds[dtype] = thr
        return thr

    def feed(self, frame: object, encoder: int, frame_no: int | None = None) -> list[DepthPiece]:
        """Add one frame (raw layout, encoder at capture, unwrapped) → the pieces it completes.

        FrameError (state unchanged) for a bad frame, a repeated or out-of-order encoder."""
        cam = self.cam
        if self._last_encoder is not None:
            if encoder == self._last_encoder:
                raise FrameError(f"repeated frame (encoder {encoder} again)")
            if encoder < self._last_encoder:
                raise FrameError(f"out of encoder order ({encoder} after {self._last_encoder})")
        top = cam.top_row(encoder)
        bottom = top - cam.rows + 1
        new_lo = bottom if self._hi is None else max(self._hi + 1, bottom)
        n_new = top - new_lo + 1
        if n_new <= 0:  # the belt moved less than a row: nothing new in this frame
            frame_heights(cam, frame, self._plane, slice(0, 1))  # still check the frame
            self._last_encoder = encoder
            self.stats.frames += 1
            return []
        _check_frame(cam, frame)
        assert isinstance(frame, np.ndarray)
        gap = self._hi is not None and new_lo - self._hi - 1 > cam.max_gap_rows
        direct = self._hi is not None and not gap  # the mask goes straight into its mosaic rows
        if direct:  # (rows past _hi: not read before they are written)
            self._ensure(top)
            b = self._base
            mask = self._mbuf[new_lo - b:top + 1 - b, :cam.cols]
        else:
            mask = np.empty((n_new, cam.cols), dtype=bool)
        heights, n_bad = self._intake(frame, n_new, top, mask)
        self._last_encoder = encoder
        self.stats.frames += 1
        self.stats.invalid_pixels += n_bad
        seq = self.stats.frames - 1 if frame_no is None else frame_no
        pieces: list[DepthPiece] = []
        if self._hi is None:
            self._reset(new_lo, gap_below=False)
        elif gap:  # dropped frame(s): close the old mosaic
            self.stats.gaps += 1
            self.stats.gap_rows += new_lo - self._hi - 1
            pieces = self._segment(encoder, seq, final="truncated") if self._start <= self._hi else []
            self._reset(new_lo, gap_below=True)
        self._ensure(top)
        b = self._base
        if self._hi + 1 < new_lo:  # a small gap: repeat the last row
            self._buf[self._hi + 1 - b:new_lo - b] = self._buf[self._hi - b]
            self._mbuf[self._hi + 1 - b:new_lo - b] = self._mbuf[self._hi - b]
            self._valid[self._hi + 1 - b:new_lo - b] = True
        if not direct:
            self._mbuf[new_lo - b:top + 1 - b, :cam.cols] = mask
        self._valid[new_lo - b:top + 1 - b] = True
        self._hi = top
        self._pending = (new_lo, top, heights)  # the new rows' heights, written where blobs are
        try:
            return pieces + self._segment(encoder, seq, final=None)
        finally:
            self._pending = None

    def flush(self) -> list[DepthPiece]:
        """End of the stream: the carried blobs are measured as they are (flagged `edge-cut`)."""
        if self._hi is None or self._start > self._hi:
            return []
        return self._segment(self._last_encoder or 0, self.stats.frames - 1, final="edge-cut")

    # -- segmentation -----------------------------------------------------------------
    def _region_mask(self) -> np.ndarray:
        """Material mask of the live rows, False-padded to a multiple of 8 rows and columns."""
        i0 = self._start - self._base
        rows = self._hi - self._start + 1
        r8 = -(-rows // 8) * 8
        self._mbuf[i0 + rows:i0 + r8] = False  # (rows past _hi: written when their frame comes)
        return self._mbuf[i0:i0 + r8]

    def _fill(self, fsl: tuple[slice, slice]) -> None:
        """Write the heights of the newest frame's rows inside `fsl` (live-row coordinates)."""
        if self._pending is None:
            return
        new_lo, top, heights = self._pending
        k0 = max(self._start + fsl[0].start, new_lo)
        k1 = min(self._start + fsl[0].stop, top + 1)
        if k0 < k1:
            b = self._base
            heights(k0, k1, fsl[1].start, fsl[1].stop, self._buf[k0 - b:k1 - b, fsl[1]])

    def _blobs(self, padded: np.ndarray, rows: int, cols: int) -> list[tuple[tuple[slice, slice], np.ndarray]]:
        """Connected blobs of the mask `padded[:rows, :cols]` as (slice, mask in the slice).

        Blobs are the 8-connected components of the mask's 2x2 blocks (pixels 2 apart or closer
        count as one blob). Labelling a whole frame costs by the pixel, bare belt or not, so the
        blocks are first grouped on 8x8 blocks (1/64 of the pixels; a group holds whole blobs),
        and the groups' 2x2 blocks, each group's box side by side in one strip, are labelled in
        one call (a call has a fixed cost of its own). The newest rows' heights are written in
        the groups' boxes on the way."""
        mask = padded[:rows, :cols]
        c2 = _any_blocks(padded, 2)  # (padded's shape is a multiple of 8: no copies)
        c8 = _any_blocks(c2, 4)
        glab, ng = ndimage.label(c8, structure=_EIGHT)
        out: list[tuple[tuple[slice, slice], np.ndarray]] = []
        if ng == 0:
            return out
        groups = []
        width = height = 0
        for gi, gsl in enumerate(ndimage.find_objects(glab), start=1):
            self._fill((slice(8 * gsl[0].start, min(8 * gsl[0].stop, rows)),
                        slice(8 * gsl[1].start, min(8 * gsl[1].stop, cols))))
            gpatch = glab[gsl]
            csl = (slice(4 * gsl[0].start, 4 * gsl[0].stop), slice(4 * gsl[1].start, 4 * gsl[1].stop))
            sub = c2[csl]
            crowded = ng > 1 and np.count_nonzero(gpatch) != np.count_nonzero(gpatch == gi)
            if crowded:  # another group's blocks lie in this one's box
                sub = sub & _up(gpatch == gi, 4, sub.shape)
            groups.append((csl, sub, crowded, width))
            width += sub.shape[1] + 1  # (a False column between boxes)
            height = max(height, sub.shape[0])
        strip = np.zeros((height, width), dtype=bool)
        for csl, sub, _, x0 in groups:
            strip[:sub.shape[0], x0:x0 + sub.shape[1]] = sub
        slab, _ = ndimage.label(strip, structure=_EIGHT)
        objs = ndimage.find_objects(slab)
        # (labels run in the strip's raster order, not group by group: a box's column says whose)
        starts = [x0 for *_, x0 in groups]
        parts_of: list[list[int]] = [[] for _ in groups]
        for j, s in enumerate(objs):
            parts_of[bisect_right(starts, s[1].start) - 1].append(j)
        for (csl, sub, crowded, x0), js in zip(groups, parts_of):
            single = len(js) == 1
            for j in js:
                s = objs[j]
                psl = (slice(csl[0].start + s[0].start, csl[0].start + s[0].stop),
                       slice(csl[1].start + s[1].start - x0, csl[1].start + s[1].stop - x0))
                fsl = (slice(2 * psl[0].start, min(2 * psl[0].stop, rows)),
                       slice(2 * psl[1].start, min(2 * psl[1].stop, cols)))
                fm = mask[fsl]
                if crowded or not single:
                    pm = slab[s] == j + 1
                    if np.count_nonzero(c2[psl]) != np.count_nonzero(pm):
                        fm = fm & _up(pm, 2, fm.shape)  # other blocks in its box: keep its own pixels
                out.append(_crop2(fsl, fm))
        return out

    def _segment(self, encoder: int, frame_no: int, final: str | None) -> list[DepthPiece]:
        """Segment the live rows. A blob on the newest row is carried to the next frame unless
        `final` (then it is measured and flagged `final`); of a carried blob that splits into
        several pieces, those clear of the newest row are measured now and the rest carried."""
        b, start, hi = self._base, self._start, self._hi
        region = self._buf[start - b:hi + 1 - b]
        rows = len(region)
        mregion = self._region_mask()
        blobs = self._blobs(mregion, rows, region.shape[1])
        carry_from = rows  # first region row still carried
        pieces: list[DepthPiece] = []
        finished: list[tuple[tuple[slice, slice], np.ndarray]] = []  # to clear from the mosaic
        min_area = self.p.min_area_px
        for sl, m in blobs:
            on_top = final is None and sl[0].stop == rows and bool(m[-1].any())
            area = int(np.count_nonzero(m))
            if area < min_area:
                if on_top:
                    carry_from = min(carry_from, sl[0].start)
                else:
                    self.stats.specks += 1
                    finished.append((sl, m))
                continue
            flags: list[str] = []
            if on_top and rows - sl[0].start > self.p.max_rows:  # never ends: measure it now
                on_top = False
                self.stats.overlong += 1
                flags.append("overlong")
            if final is not None and sl[0].stop == rows:
                flags.append(final)
            if on_top and area < 2 * min_area:
                carry_from = min(carry_from, sl[0].start)
                continue
            parts, ws = self._split(region, sl, m, area)
            if len(parts) > 1:
                flags.append("split")
                sized = [(pt, int(np.count_nonzero(pt[1]))) for pt in parts]
                big = [(*pt, n) for pt, n in sized if n >= min_area]
            else:
                big = [(*parts[0], area)]
            if on_top:
                done = [pt for pt in big if pt[0][0].stop < rows]
                if not done:
                    carry_from = min(carry_from, sl[0].start)
                    continue
                # carry what the done parts' floods did not take, where it reaches the newest
                # row; thin strips (crease pixels) are opened away except in the newest rows
                rest = m & ~np.isin(m if ws is None else ws, [pt[2] for pt in done])
                keep = ndimage.binary_opening(rest, structure=_EIGHT)
                keep[-2:] |= rest[-2:]
                rlab, _ = ndimage.label(keep, structure=_EIGHT)
                top_l = np.unique(rlab[-1])
                carry = np.isin(rlab, top_l[top_l > 0])
                carry_rows = np.flatnonzero(carry.any(axis=1))
                if len(carry_rows):
                    carry_from = min(carry_from, sl[0].start + int(carry_rows[0]))
                finished.append((sl, m & ~carry))
            else:
                done = big
                finished.append((sl, m))
            self.stats.specks += len(parts) - len(big)
            if len(done) > 1 or (len(done) == 1 and len(parts) > 1):
                self.stats.splits += 1
            for psl, pm, _, n in done:
                pieces.append(self._piece(psl, n, _smoothed_heights(region[psl], pm), start,
                                          encoder, frame_no, flags))
        # forget everything below the carried rows; clear finished blobs above them
        for sl, m in finished:
            if sl[0].stop > carry_from:
                mregion[sl][m] = False
        self._start = start + carry_from
        self.stats.pieces += len(pieces)
        return pieces

    def _split(self, region: np.ndarray, sl: tuple[slice, slice], m: np.ndarray, area: int
               ) -> tuple[list[tuple[tuple[slice, slice], np.ndarray, int]], np.ndarray]:
        """The pieces of one blob as (region slice, mask, flood label) — several when it holds
        several height peaks (any size: the caller drops specks), else the blob itself — and
        the flood labels over the blob's slice."""
        whole = [(sl, m, 1)], None
        if area < 2 * self.p.min_area_px or _ellipse_fill(m, area) > ELLIPSE_FILL:
            return whole
        z = np.where(m, region[sl], np.float32(0))
        peaks = self._peaks(z, m)
        if len(peaks) < 2:
            return whole
        ws, boxes = self._watershed(z, m, peaks)
        parts = []
        for j, box in enumerate(boxes, start=1):
            if box is None:
                continue
            pm = ws[box] == j
            if not pm.any():
                continue
            (r, c), pm = _crop((box[0], box[1]), pm)
            parts.append(((slice(sl[0].start + r.start, sl[0].start + r.stop),
                           slice(sl[1].start + c.start, sl[1].start + c.stop)), pm, j))
        return (parts, ws) if parts else whole

    def _piece(self, sl: tuple[slice, slice], area: int, heights: np.ndarray, start: int,
               encoder: int, frame_no: int, flags: list[str]) -> DepthPiece:
        cam = self.cam
        k0, k1 = start + sl[0].start, start + sl[0].stop - 1  # belt rows (inclusive)
        j0, j1 = sl[1].start, sl[1].stop - 1
        q = int(round(self.p.percentile / 100 * (len(heights) - 1)))
        h = float(np.partition(heights, q)[q])
        fl = list(flags)
        if j0 == 0 or j1 == cam.cols - 1:
            fl.append("edge")
        vb = self._valid
        b = self._base
        if (k0 - 1 - b >= 0 and not vb[k0 - 1 - b]) or (k1 + 1 - b < len(vb) and not vb[k1 + 1 - b]):
            fl.append("truncated")
        self._next_id += 1
        return DepthPiece(
            id=f"d{self._next_id}",
            s_m=self._s_of_row((k0 + k1) / 2),
            y_m=cam.across_origin_m + ((j0 + j1) / 2 + 0.5) * cam.pixel_across_m,
            a_m=(k1 - k0 + 1) * cam.pixel_along_m,
            b_m=(j1 - j0 + 1) * cam.pixel_across_m,
            h_m=h,
            area_m2=area * cam.pixel_along_m * cam.pixel_across_m,
            encoder=encoder, frame=frame_no, flags=tuple(fl))

    def _peaks(self, z: np.ndarray, m: np.ndarray) -> list[tuple[int, int]]:
        """Height peaks of a blob that stand at least split_depth above the saddle to any higher
        one, as 2x2-block positions: searched on 2x2 block means (a quarter of the pixels, a
        quarter of the noise). Candidates are the window maxima, highest first; one is merged
        into an earlier (not lower) one when a straight path to it stays above its level, else
        when the connected region above its level holds a higher pixel or an earlier candidate."""
        cnt = _pool2(m.view(np.uint8), "sum")
        sums = _pool2(z, "sum")
        zq = sums / np.maximum(cnt, 1).astype(np.float32)  # (0 off the blob: z is)
        w = max(3, self.p.peak_window_px // 2 | 1)
        cand = (zq == _window_max(zq, w)) & (zq > self.cam.min_height_m + self.p.split_depth_m)
        flat = np.flatnonzero(cand)
        if len(flat) <= 1:
            return []
        vals = zq.ravel()[flat]
        order = np.argsort(-vals, kind="stable")
        ncol = zq.shape[1]
        pos = [divmod(int(f), ncol) for f in flat[order]]
        heights = vals[order].tolist()
        depth = self.p.split_depth_m
        kept: list[tuple[int, int]] = [pos[0]]
        zq4 = None
        for k in range(1, len(pos)):
            p, zp = pos[k], heights[k]
            level = zp - depth
            # cheap: a straight path (sampled every block) to the nearest earlier candidate
            q = min(pos[:k], key=lambda o: max(abs(o[0] - p[0]), abs(o[1] - p[1])))
            n = max(abs(q[0] - p[0]), abs(q[1] - p[1]))
            if all(zq[round(p[0] + (q[0] - p[0]) * i / n), round(p[1] + (q[1] - p[1]) * i / n)] > level
                   for i in range(1, n)):
                continue
            # the region above the level, first on 4x4 blocks (their highest 2x2 mean: a block
            # is above where one of its means is, so the coarse region holds the fine one):
            # apart there is apart; else on the 2x2 means themselves
            if zq4 is None:
                zq4 = _pool2(zq, "max")
            comp, _ = ndimage.label(zq4 > level, structure=_EIGHT)
            mine = comp[p[0] // 2, p[1] // 2]
            if any(comp[o[0] // 2, o[1] // 2] == mine for o in pos[:k]) or zq4[comp == mine].max() > zp:
                comp, _ = ndimage.label(zq > level, structure=_EIGHT)  # (zq > level > 0: on the blob)
                mine = comp[p]
                if any(comp[o] == mine for o in pos[:k]) or zq[comp == mine].max() > zp:
                    continue
            kept.append(p)
        return kept if len(kept) >= 2 else []

    def _watershed(self, z: np.ndarray, m: np.ndarray, peaks: list[tuple[int, int]]
                   ) -> tuple[np.ndarray, list[tuple[slice, slice] | None]]:
        """Labels 1..len(peaks) over the blob, and a box holding each label: a marker watershed by height (flooding from the
        peaks down) on the minima of 4x4 pixel blocks (a block on a valley keeps the valley's
        depth: block means would blur the narrow valley where two pieces touch), then again
        at full resolution in a band of ±4 pixels where two labels meet, seeded from the
        pixels just outside it. (scipy's watershed_ift weighs height *differences*, not
        heights, and lets a flood run along a valley floor; skimage's flood is used.)"""
        zmin = _pool2(_pool2(np.where(m, z, np.float32(np.inf)), "min"), "min")
        mq = zmin < np.inf
        zmin[~mq] = 0
        markers = np.zeros(zmin.shape, dtype=np.int32)
        for j, (r, c) in enumerate(peaks, start=1):  # (2x2-block positions)
            markers[r // 2, c // 2] = j
        wq = _flood(-zmin, markers, mq).astype(np.uint8 if len(peaks) < 256 else np.int32)
        # each label is 4-connected to its peak by construction; the refinement below moves
        # pixels at most one block: a label's pixels lie in its blocks' box grown by a block
        rows, cols = m.shape
        boxes = [None if s is None else
                 (slice(max(4 * s[0].start - 4, 0), min(4 * s[0].stop + 4, rows)),
                  slice(max(4 * s[1].start - 4, 0), min(4 * s[1].stop + 4, cols)))
                 for s in ndimage.find_objects(wq, max_label=len(peaks))]
        # band: blocks with a 4-neighbour of another label; ring: the blocks around the band
        band_q = np.zeros_like(mq)
        d = (wq[1:] != wq[:-1]) & (wq[1:] > 0) & (wq[:-1] > 0)
        band_q[1:] |= d
        band_q[:-1] |= d
        d = (wq[:, 1:] != wq[:, :-1]) & (wq[:, 1:] > 0) & (wq[:, :-1] > 0)
        band_q[:, 1:] |= d
        band_q[:, :-1] |= d
        ws = _up(wq, 4, m.shape)
        ws *= m
        if band_q.any():
            near_q = _dilate8(band_q)  # band and ring, in blocks: their box, then pixels in it
            qsl = ndimage.find_objects(near_q.view(np.uint8))[0]
            box = (slice(4 * qsl[0].start, min(4 * qsl[0].stop, rows)),
                   slice(4 * qsl[1].start, min(4 * qsl[1].stop, cols)))
            shape = (box[0].stop - box[0].start, box[1].stop - box[1].start)
            mb = m[box]
            bb = _up(band_q[qsl], 4, shape) & mb
            near = _up(near_q[qsl], 4, shape) & mb
            wb = ws[box]
            sub = _flood(-z[box], np.where(near & ~bb, wb, 0), near, cores=True)
            wb[bb] = sub[bb]
        return ws, boxes
