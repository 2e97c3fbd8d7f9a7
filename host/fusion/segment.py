"""Depth frames → pieces: a belt-fixed mosaic of the frames, its blobs, and their measures.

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
blob: box from its pixel extent, height as a high percentile of its smoothed heights; a
blob of touching pieces is split by `host.fusion.split`.
"""
from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import ndimage

from foundation.config import Config
from host.fusion.camera import DepthCamera, FrameError, check_frame, frame_heights, material_threshold
from host.fusion.masks import EIGHT, any_blocks, crop_spread, smoothed_heights, upsample
from host.fusion.split import BlobSplitter


@dataclass(frozen=True)
class SegmentParams:
    """Segmentation settings from [fusion] (pixel units derived from the camera)."""

    min_area_px: int
    percentile: float
    split_depth_m: float
    peak_window_px: int
    split_step_m: float
    max_rows: int  # a blob longer than this is forced out of the carry band

    @classmethod
    def from_config(cls, cfg: Config, cam: DepthCamera) -> "SegmentParams":
        f = cfg.fusion
        px_area = cam.pixel_along_m * cam.pixel_across_m
        window = max(3, int(round(f.peak_spacing_m / min(cam.pixel_along_m, cam.pixel_across_m))) | 1)
        max_rows = int(np.ceil(2 * cfg.material.max_size_m / cam.pixel_along_m))
        return cls(max(1, int(round(f.min_piece_area_m2 / px_area))), f.height_percentile,
                   f.split_depth_m, window, f.split_step_m, max_rows)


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
    unsplit: int = 0  # blobs measured whole that are shaped like several pieces (flagged `unsplit`)



HIDDEN_SHARE = 0.5  # of its shadow's length, the most of its footprint a convex piece hides (a dome: 41-50 %, an ellipsoid: 8-17 %)


def _mirrored(lo: float, hi: float, mid: float, cam: float, shade: float) -> tuple[float, float]:
    """An extent [lo, hi] seen from `cam` (same units): its far end extended to the mirror of the
    near end about `mid`, by at most `shade` × its distance from the camera (a shadow's length)."""
    if (lo + hi) / 2 >= cam:  # the far side is the high end
        return lo, min(max(hi, 2 * mid - lo), hi + shade * (hi - cam))
    return max(min(lo, 2 * mid - hi), lo - shade * (cam - lo)), hi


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
        self.splitter = BlobSplitter(params, cam.min_height_m)
        self.seen_from: tuple[float, float, float] | None = None  # a pinhole camera's optical centre (x, y, z)
        self._plane = cam.plane_m()
        if isinstance(self._plane, np.ndarray):
            self._plane_lo, self._plane_hi = self._plane.min(), self._plane.max()
        else:
            self._plane_lo = self._plane_hi = np.float32(self._plane)
        self._raw_thr = material_threshold(cam, self._plane)
        self._thresholds: dict[np.dtype, np.ndarray] = {}
        cap = 3 * cam.rows + params.max_rows + 16
        self._buf = np.zeros((cap, cam.cols), dtype=np.float32)  # heights (valid under the mask)
        self._mbuf = np.zeros((cap + 8, -(-cam.cols // 8) * 8), dtype=bool)  # material (False-padded)
        self._valid = np.ones(cap, dtype=bool)  # False for a row of a coverage gap
        self._row_at = np.zeros(cap, dtype=np.int32)  # the frame row each belt row was taken from
        self._base = 0  # belt row of _buf[0]
        self._start = 0  # first belt row not yet segmented (or carried)
        self._hi: int | None = None  # newest belt row written
        self._last_encoder: int | None = None
        self._next_id = 0
        self._first_row: int | None = None  # the stream's first belt row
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
        assert self._hi is not None, "_ensure runs once a mosaic is open (_reset set _hi)"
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
            row_at = np.zeros(cap, dtype=np.int32)
            row_at[:n_keep] = self._row_at[i0:i0 + n_keep]
            self._buf, self._mbuf, self._valid, self._row_at = buf, mbuf, valid, row_at
        else:
            self._buf[:n_keep] = self._buf[i0:i0 + n_keep]  # (numpy buffers overlapping copies)
            self._mbuf[:n_keep] = self._mbuf[i0:i0 + n_keep]
            self._valid[:n_keep] = self._valid[i0:i0 + n_keep]
            self._row_at[:n_keep] = self._row_at[i0:i0 + n_keep]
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
                if not isinstance(plane, np.ndarray):  # a level plane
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
        check_frame(cam, frame)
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
            self._first_row = new_lo  # a piece on it was already cut by the view: `edge-cut`
        elif gap:  # dropped frame(s): close the old mosaic
            self.stats.gaps += 1
            self.stats.gap_rows += new_lo - self._hi - 1
            pieces = self._segment(encoder, seq, final="truncated") if self._start <= self._hi else []
            self._reset(new_lo, gap_below=True)
        self._ensure(top)
        b = self._base
        assert self._hi is not None, "_reset above or an earlier frame set it"
        if self._hi + 1 < new_lo:  # a small gap: repeat the last row
            self._buf[self._hi + 1 - b:new_lo - b] = self._buf[self._hi - b]
            self._mbuf[self._hi + 1 - b:new_lo - b] = self._mbuf[self._hi - b]
            self._valid[self._hi + 1 - b:new_lo - b] = True
        if not direct:
            self._mbuf[new_lo - b:top + 1 - b, :cam.cols] = mask
        self._valid[new_lo - b:top + 1 - b] = True
        self._row_at[new_lo - b:top + 1 - b] = np.arange(top - new_lo, -1, -1)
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
        assert self._hi is not None, "called from _segment, on an open mosaic"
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
        c2 = any_blocks(padded, 2)  # (padded's shape is a multiple of 8: no copies)
        c8 = any_blocks(c2, 4)
        glab, ng = ndimage.label(c8, structure=EIGHT)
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
                sub = sub & upsample(gpatch == gi, 4, sub.shape)
            groups.append((csl, sub, crowded, width))
            width += sub.shape[1] + 1  # (a False column between boxes)
            height = max(height, sub.shape[0])
        strip = np.zeros((height, width), dtype=bool)
        for csl, sub, _, x0 in groups:
            strip[:sub.shape[0], x0:x0 + sub.shape[1]] = sub
        slab, _ = ndimage.label(strip, structure=EIGHT)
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
                        fm = fm & upsample(pm, 2, fm.shape)  # other blocks in its box: keep its own pixels
                out.append(crop_spread(fsl, fm))
        return out

    def _segment(self, encoder: int, frame_no: int, final: str | None) -> list[DepthPiece]:
        """Segment the live rows. A blob on the newest row is carried to the next frame unless
        `final` (then it is measured and flagged `final`); of a carried blob that splits into
        several pieces, those clear of the newest row are measured now and the rest carried."""
        b, start, hi = self._base, self._start, self._hi
        assert hi is not None, "_segment runs on an open mosaic (push and flush check _hi)"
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
            parts, ws = self.splitter.split(region, sl, m, area)
            if self.splitter.suspect:
                flags.append("unsplit")
                self.stats.unsplit += 1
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
                keep = ndimage.binary_opening(rest, structure=EIGHT)
                keep[-2:] |= rest[-2:]
                rlab, _ = ndimage.label(keep, structure=EIGHT)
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
                pieces.append(self._piece(psl, n, smoothed_heights(region[psl], pm), region[psl], pm, start,
                                          encoder, frame_no, flags))
        # forget everything below the carried rows; clear finished blobs above them
        for sl, m in finished:
            if sl[0].stop > carry_from:
                mregion[sl][m] = False
        self._start = start + carry_from
        self.stats.pieces += len(pieces)
        return pieces

    def _piece(self, sl: tuple[slice, slice], area: int, heights: np.ndarray, z: np.ndarray, m: np.ndarray,
               start: int, encoder: int, frame_no: int, flags: list[str]) -> DepthPiece:
        cam = self.cam
        k0, k1 = start + sl[0].start, start + sl[0].stop - 1  # belt rows (inclusive)
        q = int(round(self.p.percentile / 100 * (len(heights) - 1)))
        h = float(np.partition(heights, q)[q])
        j0, j1 = float(sl[1].start), float(sl[1].stop - 1)
        r0, r1 = float(k0), float(k1)
        if self.seen_from is not None:
            j0, j1, r0, r1 = self._unhide(j0, j1, k0, k1, z, m, h)
        fl = list(flags)
        if sl[1].start == 0 or sl[1].stop == cam.cols:
            fl.append("edge")
        vb = self._valid
        b = self._base
        if (k0 - 1 - b >= 0 and not vb[k0 - 1 - b]) or (k1 + 1 - b < len(vb) and not vb[k1 + 1 - b]):
            fl.append("truncated")
        if k0 == self._first_row and "edge-cut" not in fl:
            fl.append("edge-cut")
        self._next_id += 1
        return DepthPiece(
            id=f"d{self._next_id}",
            s_m=self._s_of_row((r0 + r1) / 2),
            y_m=cam.across_origin_m + ((j0 + j1) / 2 + 0.5) * cam.pixel_across_m,
            a_m=(r1 - r0 + 1) * cam.pixel_along_m,
            b_m=(j1 - j0 + 1) * cam.pixel_across_m,
            h_m=h,
            area_m2=area * cam.pixel_along_m * cam.pixel_across_m,
            encoder=encoder, frame=frame_no, flags=tuple(fl))

    def _unhide(self, j0: float, j1: float, k0: int, k1: int, z: np.ndarray, m: np.ndarray, h: float
                ) -> tuple[float, float, float, float]:
        """Column and belt-row extent of a piece seen by a pinhole camera, its far sides (away
        from the camera, partly hidden behind the piece) restored: mirrored from the near side
        about the centre of the piece's top (its cells above 90 % of h), by at most HIDDEN_SHARE of
        the length of the shadow of a piece of height h. Along the belt, where the camera was is told by
        the frame row each belt row was taken from."""
        x_cam, y_cam, z_cam = self.seen_from  # type: ignore[misc]
        cam = self.cam
        top = m & (z >= np.float32(0.9 * h))
        if not top.any() or h >= 0.95 * z_cam:
            return j0, j1, float(k0), float(k1)
        rows_top, cols_top = np.nonzero(top)
        shade = HIDDEN_SHARE * h / (z_cam - h)  # the shadow's length per unit of distance from the camera
        col = (y_cam - cam.across_origin_m) / cam.pixel_across_m - 0.5  # the camera's column
        j0, j1 = _mirrored(j0, j1, j0 + float(cols_top.mean()), col, shade)
        # along: belt rows grow upstream; the frame row of the piece's rows says where they were seen
        b = self._base
        at = self._row_at[k0 - b:k1 + 1 - b]
        row_cam = (x_cam - cam.upstream_edge_m) / cam.pixel_along_m - 0.5  # the camera's frame row
        # frame row i of belt row k: i = T − k for the frame's top T; mirror in frame rows of the mean T
        t_mean = float(np.mean(at + np.arange(k0, k1 + 1)))
        i0, i1 = t_mean - k1, t_mean - k0
        i_top = t_mean - (k0 + float(rows_top.mean()))
        i0, i1 = _mirrored(i0, i1, i_top, row_cam, shade)
        return j0, j1, t_mean - i1, t_mean - i0

