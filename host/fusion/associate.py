"""NIR ↔ depth association: belt-fixed positions, gated optimal assignment.

Both cameras see the belt at different places and times; a detection at encoder count E
with centre x (downstream of the NIR line) has the belt-fixed position s = E/pulses_per_m − x,
the same for the NIR and the depth view of one piece. Pairs farther apart than the gate
(centre distance in s and y) cannot match; inside it the cost is the centre distance plus
`size_weight`·(|Δa| + |Δb|), and `scipy.optimize.linear_sum_assignment` finds the cheapest
one-to-one matching, per connected group of candidate pairs (so long pools stay cheap).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

_FAR = 1e9


def candidate_pairs(s1: np.ndarray, y1: np.ndarray, s2: np.ndarray, y2: np.ndarray,
                    gate_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index pairs (i, j, distance) with centre distance ≤ gate, found by sorting on s."""
    if len(s1) == 0 or len(s2) == 0:
        e = np.zeros(0, dtype=np.intp)
        return e, e, np.zeros(0)
    order = np.argsort(s2, kind="stable")
    s2s = s2[order]
    lo = np.searchsorted(s2s, s1 - gate_m, side="left")
    hi = np.searchsorted(s2s, s1 + gate_m, side="right")
    counts = hi - lo
    ii = np.repeat(np.arange(len(s1)), counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    jj = order[np.repeat(lo, counts) + offs]
    d = np.hypot(s1[ii] - s2[jj], y1[ii] - y2[jj])
    keep = d <= gate_m
    return ii[keep], jj[keep], d[keep]


def _pair_groups(ii: list[int], jj: list[int], n: int) -> np.ndarray:
    """For each candidate pair (ii[k], jj[k]) of nodes 0..n-1, a label of its connected group
    (union-find: the few pairs of a pool cost far less than building a sparse graph)."""
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in zip(ii, jj):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    return np.array([find(a) for a in ii])


def match(s1: np.ndarray, y1: np.ndarray, a1: np.ndarray, b1: np.ndarray,
          s2: np.ndarray, y2: np.ndarray, a2: np.ndarray, b2: np.ndarray,
          gate_m: float, size_weight: float) -> list[tuple[int, int, float]]:
    """Optimal one-to-one matching of set 1 to set 2 within the gate: [(i, j, distance)]."""
    ii, jj, d = candidate_pairs(s1, y1, s2, y2, gate_m)
    if len(ii) == 0:
        return []
    cost = d + size_weight * (np.abs(a1[ii] - a2[jj]) + np.abs(b1[ii] - b2[jj]))
    pair_comp = _pair_groups(ii.tolist(), (jj + len(s1)).tolist(), len(s1) + len(s2))
    out: list[tuple[int, int, float]] = []
    order = np.argsort(pair_comp, kind="stable")
    bounds = np.flatnonzero(np.diff(pair_comp[order])) + 1
    for grp in np.split(order, bounds):
        gi, gj = ii[grp], jj[grp]
        if len(grp) == 1:
            out.append((int(gi[0]), int(gj[0]), float(d[grp[0]])))
            continue
        ui, ri = np.unique(gi, return_inverse=True)
        uj, rj = np.unique(gj, return_inverse=True)
        m = np.full((len(ui), len(uj)), _FAR)
        m[ri, rj] = cost[grp]
        dist = np.full((len(ui), len(uj)), np.inf)
        dist[ri, rj] = d[grp]
        rows, cols = linear_sum_assignment(m)
        for r, c in zip(rows, cols):
            if m[r, c] < _FAR:
                out.append((int(ui[r]), int(uj[c]), float(dist[r, c])))
    return out
