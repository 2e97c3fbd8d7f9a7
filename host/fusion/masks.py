"""Mask and height-map primitives of the segmenter: block pooling, window maxima, crops, floods.

Small arrays (one blob's box) dominate, so these avoid the per-call overhead of the general
library functions where it matters (block views instead of np.pad, word-wide bool ORs).
"""
from __future__ import annotations

from typing import cast

import numpy as np
from skimage.segmentation import watershed

EIGHT = np.ones((3, 3), dtype=bool)


def padded(a: np.ndarray, k: int, fill: float = 0) -> np.ndarray:
    """`a` padded with `fill` (0, False) to a multiple of `k` in both axes (itself when it is one)."""
    r, c = a.shape
    if r % k == 0 and c % k == 0:
        return a
    b = np.full((-(-r // k) * k, -(-c // k) * k), fill, dtype=a.dtype)  # (np.pad is slow on small arrays)
    b[:r, :c] = a
    return b


_WORD = {2: np.uint16, 4: np.uint32, 8: np.uint64}
_SPREAD = {2: 0x0101, 4: 0x01010101, 8: 0x0101010101010101}


def any_blocks(a: np.ndarray, k: int = 2) -> np.ndarray:
    """k x k blocks of a bool array (k = 2, 4 or 8; odd edges padded with False): any set.
    Rows are OR-ed as whole contiguous rows, columns by reading k bools as one k-byte word."""
    a = padded(a, k)
    rows = a[0::k] | a[1::k]
    for i in range(2, k):
        rows |= a[i::k]
    return rows.view(_WORD[k]) != 0


def pool2(a: np.ndarray, how: str) -> np.ndarray:
    """2x2 blocks of `a`: "any", "sum", "min" or "max" (odd edges padded with 0/False, inf for "min")."""
    if how == "any":
        return any_blocks(a, 2)
    a = padded(a, 2, np.inf if how == "min" else 0)
    if how == "min":
        rows = np.minimum(a[0::2], a[1::2])
        return np.minimum(rows[:, 0::2], rows[:, 1::2])
    if how == "max":
        rows = np.maximum(a[0::2], a[1::2])
        return np.maximum(rows[:, 0::2], rows[:, 1::2])
    rows = a[0::2] + a[1::2]
    return rows[:, 0::2] + rows[:, 1::2]


def upsample(a: np.ndarray, k: int, shape: tuple[int, int]) -> np.ndarray:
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


def smoothed_heights(z: np.ndarray, m: np.ndarray) -> np.ndarray:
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


_BASIS = np.stack([np.ones(16384), np.arange(16384.0), np.arange(16384.0) ** 2], axis=1)  # 1, i, i² per index


def ellipse_fill(m: np.ndarray, area: int) -> float:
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


def window_max(a: np.ndarray, w: int) -> np.ndarray:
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


def dilate8(a: np.ndarray) -> np.ndarray:
    """Binary dilation by one pixel, 8-connected (cheaper than ndimage's for small arrays)."""
    out = a.copy()
    out[1:] |= a[:-1]
    out[:-1] |= a[1:]
    col = out.copy()
    out[:, 1:] |= col[:, :-1]
    out[:, :-1] |= col[:, 1:]
    return out



def flood(image: np.ndarray, markers: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Marker watershed of `image` (4-connected, lowest first) inside `mask`; int32 labels."""
    return watershed(image, markers, connectivity=1, mask=mask).astype(np.int32, copy=False)


def crop_spread(sl: tuple[slice, slice], m: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray]:
    """`crop` for a mask spread from 2x2 blocks over its box: each edge row and column of
    blocks holds a pixel, so the box shrinks by at most one pixel on each side."""
    r0 = 0 if m[0].any() else 1
    r1 = len(m) if m[-1].any() else len(m) - 1
    c0 = 0 if m[:, 0].any() else 1
    c1 = m.shape[1] if m[:, -1].any() else m.shape[1] - 1
    return ((slice(sl[0].start + r0, sl[0].start + r1), slice(sl[1].start + c0, sl[1].start + c1)),
            m[r0:r1, c0:c1])


def crop(sl: tuple[slice, slice], m: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray]:
    """Shrink a slice (and its mask) to the mask's bounding box."""
    # (numpy's stubs type any(axis=...) as "bool or array"; with an axis of a 2-D mask it is a 1-D array)
    ra, ca = cast(np.ndarray, m.any(axis=1)), cast(np.ndarray, m.any(axis=0))
    r0, r1 = int(ra.argmax()), len(ra) - int(ra[::-1].argmax())
    c0, c1 = int(ca.argmax()), len(ca) - int(ca[::-1].argmax())
    return ((slice(sl[0].start + r0, sl[0].start + r1), slice(sl[1].start + c0, sl[1].start + c1)),
            m[r0:r1, c0:c1])


