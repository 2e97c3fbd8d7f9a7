"""Splitting one blob of touching pieces: height peaks, and a marker watershed between them.

Only a blob that is not ellipse-like (second moments) is searched for several height peaks
(maxima at least `fusion.split_depth_m` above the saddle between them); only a blob with
several peaks is split, by a marker watershed on height on block minima, refined at full
resolution where two pieces meet.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from host.fusion.masks import EIGHT, crop, dilate8, ellipse_fill, flood, pool2, upsample, window_max

if TYPE_CHECKING:
    from host.fusion.segment import SegmentParams

ELLIPSE_FILL = 0.975  # a blob at least this ellipse-like is taken for one piece without a peak search
CLUSTER_FILL = 0.90  # a blob less ellipse-like than this (two like circles: 0.89) that is not split is flagged

Part = tuple[tuple[slice, slice], np.ndarray, int]  # (region slice, mask in it, flood label)


class BlobSplitter:
    """The pieces of one blob of the mosaic (see the module docstring)."""

    def __init__(self, params: "SegmentParams", min_height_m: float) -> None:
        self.p = params
        self.min_height_m = min_height_m
        self.suspect = False  # the last blob split() left whole looks like several pieces

    def split(self, region: np.ndarray, sl: tuple[slice, slice], m: np.ndarray, area: int
               ) -> tuple[list[Part], np.ndarray | None]:
        """The pieces of one blob as (region slice, mask, flood label) — several when it holds
        several height peaks (any size: the caller drops specks), else the blob itself — and
        the flood labels over the blob's slice."""
        whole: tuple[list[Part], np.ndarray | None] = [(sl, m, 1)], None
        self.suspect = False
        if area < 2 * self.p.min_area_px:
            return whole
        fill = ellipse_fill(m, area)
        if fill > ELLIPSE_FILL:
            return whole
        z = np.where(m, region[sl], np.float32(0))
        peaks = self._peaks(z, m)
        if len(peaks) < 2:
            cut = self._cut(z, m)
            if cut is None:
                # shaped like several pieces, but no step or valley between them: flag it
                self.suspect = fill < CLUSTER_FILL
                return whole
            ws, boxes = cut
        else:
            ws, boxes = self._watershed(z, m, peaks)
        parts: list[Part] = []
        for j, box in enumerate(boxes, start=1):
            if box is None:
                continue
            pm = ws[box] == j
            if not pm.any():
                continue
            (r, c), pm = crop((box[0], box[1]), pm)
            parts.append(((slice(sl[0].start + r.start, sl[0].start + r.stop),
                           slice(sl[1].start + c.start, sl[1].start + c.stop)), pm, j))
        return (parts, ws) if parts else whole

    def _cut(self, z: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, list[tuple[slice, slice] | None]] | None:
        """Labels and boxes of the pieces of a blob with one height peak that is still several
        pieces: cut along steps (a pixel with a neighbour higher by `fusion.split_step_m`: a low
        piece against a taller one) and creases (a pixel lower by `fusion.split_depth_m` than
        both its neighbours two pixels away across the crease, heights smoothed along it: a
        valley one or two pixels wide), the rest opened by a pixel (so a gap in a cut line does
        not join two sides) and labelled; with two or more sizeable parts, the blob is flooded
        from them by height. None: one piece."""
        step, depth = np.float32(self.p.split_step_m), np.float32(self.p.split_depth_m)
        cut = (window_max(z, 3) - z) > step
        zr = np.zeros_like(z)  # smoothed along columns (a crease running along them)
        zr[1:-1] = (z[:-2] + z[1:-1] + z[2:]) * np.float32(1 / 3)
        cut[:, 2:-2] |= (zr[:, :-4] - zr[:, 2:-2] > depth) & (zr[:, 4:] - zr[:, 2:-2] > depth)
        zc = np.zeros_like(z)
        zc[:, 1:-1] = (z[:, :-2] + z[:, 1:-1] + z[:, 2:]) * np.float32(1 / 3)
        cut[2:-2] |= (zc[:-4] - zc[2:-2] > depth) & (zc[4:] - zc[2:-2] > depth)
        cut &= m
        if not cut.any():
            return None
        seeds = ndimage.binary_erosion(m & ~cut, structure=EIGHT)
        lab, n = ndimage.label(seeds)
        if n < 2:
            return None
        sizes = np.bincount(lab.ravel(), minlength=n + 1)
        big = np.flatnonzero(sizes >= max(self.p.min_area_px // 2, 8))
        big = big[big > 0]
        if len(big) < 2:
            return None
        relabel = np.zeros(n + 1, dtype=np.int32)
        relabel[big] = np.arange(1, len(big) + 1)
        ws = flood(-z, relabel[lab], m)
        return ws, list(ndimage.find_objects(ws, max_label=len(big)))

    def _peaks(self, z: np.ndarray, m: np.ndarray) -> list[tuple[int, int]]:
        """Height peaks of a blob that stand at least split_depth above the saddle to any higher
        one, as 2x2-block positions: searched on 2x2 block means (a quarter of the pixels, a
        quarter of the noise). Candidates are the window maxima, highest first; one is merged
        into an earlier (not lower) one when a straight path to it stays above its level, else
        when the connected region above its level holds a higher pixel or an earlier candidate."""
        cnt = pool2(m.view(np.uint8), "sum")
        sums = pool2(z, "sum")
        zq = sums / np.maximum(cnt, 1).astype(np.float32)  # (0 off the blob: z is)
        w = max(3, self.p.peak_window_px // 2 | 1)
        cand = (zq == window_max(zq, w)) & (zq > self.min_height_m + self.p.split_depth_m)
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
                zq4 = pool2(zq, "max")
            comp, _ = ndimage.label(zq4 > level, structure=EIGHT)
            mine = comp[p[0] // 2, p[1] // 2]
            if any(comp[o[0] // 2, o[1] // 2] == mine for o in pos[:k]) or zq4[comp == mine].max() > zp:
                comp, _ = ndimage.label(zq > level, structure=EIGHT)  # (zq > level > 0: on the blob)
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
        zmin = pool2(pool2(np.where(m, z, np.float32(np.inf)), "min"), "min")
        mq = zmin < np.inf
        zmin[~mq] = 0
        markers = np.zeros(zmin.shape, dtype=np.int32)
        for j, (r, c) in enumerate(peaks, start=1):  # (2x2-block positions)
            markers[r // 2, c // 2] = j
        wq: np.ndarray = flood(-zmin, markers, mq).astype(np.uint8 if len(peaks) < 256 else np.int32)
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
        ws = upsample(wq, 4, m.shape)
        ws *= m
        if band_q.any():
            near_q = dilate8(band_q)  # band and ring, in blocks: their box, then pixels in it
            qsl = ndimage.find_objects(near_q.view(np.uint8))[0]
            box = (slice(4 * qsl[0].start, min(4 * qsl[0].stop, rows)),
                   slice(4 * qsl[1].start, min(4 * qsl[1].stop, cols)))
            shape = (box[0].stop - box[0].start, box[1].stop - box[1].start)
            mb = m[box]
            bb = upsample(band_q[qsl], 4, shape) & mb
            near = upsample(near_q[qsl], 4, shape) & mb
            wb = ws[box]
            sub = flood(-z[box], np.where(near & ~bb, wb, 0), near)
            wb[bb] = sub[bb]
        return ws, boxes

