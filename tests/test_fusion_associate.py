"""NIR ↔ depth association: gated optimal assignment, encoder alignment across the two cameras."""
from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from host.fusion.associate import candidate_pairs, match
from host.fusion.fuser import EncoderUnwrapper


def arrays(*cols):
    return [np.array(c, dtype=float) for c in cols]


def test_gate_excludes_far_pairs():
    s1, y1, a1, b1 = arrays([0.0, 1.0], [0.1, 0.1], [0.1, 0.1], [0.1, 0.1])
    s2, y2, a2, b2 = arrays([0.01, 1.2], [0.1, 0.1], [0.1, 0.1], [0.1, 0.1])
    assert match(s1, y1, a1, b1, s2, y2, a2, b2, 0.04, 0.0) == [(0, 0, 0.01)]


def test_optimal_not_greedy():
    # greedy by distance would pair 0-0 (0.010) and leave 1 unmatched; optimal pairs both
    s1, y1 = arrays([0.000, 0.030], [0.0, 0.0])
    s2, y2 = arrays([0.010, -0.025], [0.0, 0.0])
    z = np.zeros(2)
    got = sorted((i, j) for i, j, _ in match(s1, y1, z, z, s2, y2, z, z, 0.04, 0.0))
    assert got == [(0, 1), (1, 0)]


def test_size_term_separates_touching_pieces_of_different_size():
    # two NIR boxes equally far from two depth pieces: the sizes decide
    s1, y1, a1, b1 = arrays([0.00, 0.00], [0.00, 0.06], [0.05, 0.15], [0.05, 0.15])
    s2, y2, a2, b2 = arrays([0.00, 0.00], [0.03, 0.03], [0.15, 0.05], [0.15, 0.05])
    got = sorted((i, j) for i, j, _ in match(s1, y1, a1, b1, s2, y2, a2, b2, 0.04, 0.25))
    assert got == [(0, 1), (1, 0)]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 0.3), st.floats(0, 0.3)), min_size=1, max_size=6),
       st.lists(st.tuples(st.floats(0, 0.3), st.floats(0, 0.3)), min_size=1, max_size=6))
def test_matching_is_minimal_among_all_maximum_gated_matchings(p1, p2):
    s1, y1 = map(np.array, zip(*p1))
    s2, y2 = map(np.array, zip(*p2))
    z1, z2 = np.zeros(len(s1)), np.zeros(len(s2))
    gate = 0.08
    got = match(s1, y1, z1, z1, s2, y2, z2, z2, gate, 0.0)
    assert len({i for i, _, _ in got}) == len(got) == len({j for _, j, _ in got})
    assert all(d <= gate for _, _, d in got)
    d = np.hypot(s1[:, None] - s2[None, :], y1[:, None] - y2[None, :])
    ok = d <= gate
    # brute force: the most pairs, then the least total distance
    best = (0, 0.0)
    n1, n2 = len(s1), len(s2)
    for k in range(min(n1, n2), 0, -1):
        found = None
        for rows in itertools.combinations(range(n1), k):
            for cols in itertools.permutations(range(n2), k):
                if all(ok[r, c] for r, c in zip(rows, cols)):
                    tot = sum(d[r, c] for r, c in zip(rows, cols))
                    found = tot if found is None else min(found, tot)
        if found is not None:
            best = (k, found)
            break
    assert len(got) == best[0]
    assert sum(x for _, _, x in got) <= best[1] + 1e-9


def test_candidate_pairs_match_brute_force():
    rng = np.random.default_rng(0)
    s1, y1, s2, y2 = (rng.uniform(0, 2, 200) for _ in range(4))
    ii, jj, d = candidate_pairs(s1, y1, s2, y2, 0.1)
    full = np.hypot(s1[:, None] - s2[None, :], y1[:, None] - y2[None, :])
    assert set(zip(ii.tolist(), jj.tolist())) == set(zip(*np.nonzero(full <= 0.1)))


def test_encoder_unwrap_across_the_signed_32_bit_wrap():
    u = EncoderUnwrapper()
    raw = [2 ** 31 - 5000, 2 ** 31 - 10, -(2 ** 31) + 20, -(2 ** 31) + 9000]
    wrapped = [((v + 2 ** 31) % 2 ** 32) - 2 ** 31 for v in raw]
    got = [u(v) for v in wrapped]
    assert np.all(np.diff(got) > 0)
    assert got[2] - got[1] == 30
