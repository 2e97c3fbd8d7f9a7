"""host.plan_stream in process: the fast path writes exactly what the careful per-line path and
json.dumps would write, on ordinary and on odd lines."""
from __future__ import annotations

import json
import random
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_plan_cli import BAD_LINES, detection

from foundation.config import load_config
from host.json_text import error_line, float_texts, ids_texts, int_texts
from host.plan_stream import LinePlanner, read_batches
from host.plan_text import plan_texts
from host.planner import Planner

CFG = load_config(None, ["geometry.target_m=0.52"])  # some tall pieces are unplannable

ODD = [bad for bad, _, _ in BAD_LINES] + [
    detection(id=[1, 2]), detection(id={"a": 1}), detection(id=None), detection(id=1.5),
    detection(id=True), detection(id="é ü \" \\ \n"), detection(id=2 ** 70), detection(id=-3),
    detection(encoder=2.0 ** 40), detection(lane=2.0), detection(a_m=1), detection(x_m=3),
    detection(x_m=-0.0), detection(encoder=2 ** 63), detection(encoder=-2 ** 63),
    detection(encoder=2 ** 63 - 1), detection(lane=10 ** 30), detection(h_m=0.25, a_m=0.25, b_m=0.25),
    " " + detection(id="leading blank"), detection(id="trailing") + "  \r", "\ufeff" + detection(id="bom"),
    '{"id": 5, "class": "coal", "lane": 1.0}', '{"id": "c", "class": "coal", "lane": true}',
    '{"id": 1, "class": "gangue", "encoder": 1, "lane": 0, "x_m": 0, "a_m": 0.1, "b_m": 0.1, "h_m": 0.1, "id": 2}',
    '{"id": "dup", "class": "gangue", "class": "coal", "lane": 0}', "{}", "null", "", "   ",
    '{"id":1}{"id":2}', detection(encoder=10 ** 25), detection(lane=-10 ** 25), detection(id=10 ** 30),
    detection(id=[10 ** 25, {"a": 10 ** 21}]), detection(id=-2 ** 64), detection(x_m=10 ** 20),
    detection(a_m=10 ** 25), detection(**{"class": 10 ** 25}), detection(**{"class": [10 ** 25]}),
    '{"id": NaN, "class": "coal", "lane": 0}', "\f" + detection(id="formfeed"), detection(id="\ud800"),
    '{"id": "c", "class": "coal", "lane": 1, "lane": 2}', '{"id": null, "class": "coal", "lane": 0}',
    '{"id": 2.5, "class": "coal", "lane": 3}', '{"id": [1, {"k": 18446744073709551616}], "class": "coal", "lane": 2}',
    '{"id": 18446744073709551616, "class": "coal", "lane": 2}', '{"id": "c", "class": "coal", "lane": 18446744073709551615}',
    '{"id": "c", "class": "coal", "lane": -9223372036854775809}', detection(encoder=2 ** 64 - 1),
    detection(encoder=-2 ** 63 - 1), detection(x_m=1e300), detection(x_m=2.0 ** 63),
    detection(a_m=[10 ** 25]), detection(x_m={"k": 2 ** 70}), detection(lane=[2 ** 65]), detection(h_m=[1.5]), "\ufeff" + '{"id": 3, "class": "coal", "lane": 0}', '{"id": 9, "class": "gangue", "encoder": 1, "lane": 0, "x_m": '
    + "9" * 400 + ', "a_m": 0.1, "b_m": 0.1, "h_m": 0.1}',
]


def corpus(n: int, seed: int) -> list[bytes]:
    rng = random.Random(seed)
    lines = []
    for k in range(n):
        r = rng.random()
        if r < 0.2:
            lines.append(json.dumps({"id": f"c{k}", "class": "coal", "lane": rng.randrange(4)}))
        elif r < 0.3:
            lines.append(rng.choice(ODD))
        else:
            lines.append(detection(id=k if r < 0.6 else f"g{k}", lane=rng.randrange(4),
                                   encoder=rng.randrange(-2 ** 40, 2 ** 40), x_m=rng.uniform(-0.2, 0.2),
                                   a_m=rng.uniform(0.02, 0.3), b_m=rng.uniform(0.02, 0.3),
                                   h_m=rng.choice([rng.uniform(0.02, 0.3), 0.05])))
    return [line.encode() for line in lines]


PLANNER = Planner(CFG)


def run(lines: list[bytes], fast: bool, chunk: int) -> list[str]:
    lp = LinePlanner(PLANNER, fast=fast)
    out = []
    for k in range(0, len(lines), chunk):
        out += lp.plan_lines(lines[k:k + chunk])
    return out


@pytest.mark.parametrize("chunk", [1, 13, 5000])
def test_fast_path_output_is_the_careful_paths(chunk):
    lines = corpus(3000, seed=chunk)
    fast, careful = run(lines, True, chunk), run(lines, False, chunk)
    assert len(fast) == len(careful) == sum(1 for x in lines if x.strip())
    for a, b in zip(fast, careful):
        assert a == b
    for line in fast:  # every line is what json.dumps writes for its values
        assert json.dumps(json.loads(line)) == line


def test_careful_path_is_json_dumps_of_the_record():
    # the reference formatting: {"id", "lane"} + Plans.record(k), by json.dumps
    lp = LinePlanner(Planner(CFG))
    lines = [detection(id=f"p{k}", a_m=0.05 + k * 0.01) for k in range(20)]
    out = lp.plan_lines([x.encode() for x in lines])
    a = np.array([0.05 + k * 0.01 for k in range(20)])
    n = len(a)
    plans = Planner(CFG).plan(a, np.full(n, 0.12), np.full(n, 0.08), np.full(n, 0.02),
                              np.full(n, 1000, dtype=np.int64))
    for k in range(n):
        rec = {"id": f"p{k}", "lane": 1}
        rec.update(plans.record(k))
        assert out[k] == json.dumps(rec)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=30))
def test_float_texts_are_repr(values):
    assert float_texts(np.array(values, dtype=float)) == [repr(v) for v in values]


def test_float_texts_across_magnitudes():
    rng = np.random.default_rng(0)
    v = rng.standard_normal(20000) * 10.0 ** rng.integers(-12, 22, 20000)
    v = np.concatenate([v, [0.0, -0.0, 1e-4, 9.999999999999999e-05, 1e15, 999999999999999.9, 1e16, 5e-324]])
    assert float_texts(v) == [repr(x) for x in v.tolist()]


def test_int_and_id_texts_are_json():
    ints = [0, -1, 2 ** 63 - 1, -2 ** 63, 2 ** 64 + 5, 17]
    assert int_texts(ints) == [json.dumps(i) for i in ints]
    for ids in (["a", "é", "\u2028", "q\"uote"], [1, 2, -3], [1, "a", None, 1.5, True, [1]]):
        assert ids_texts(ids) == [json.dumps(i) for i in ids]


def test_line_numbers_continue_across_batches():
    lp = LinePlanner(Planner(CFG))
    lp.plan_lines([b"{bad", b""])
    out = lp.plan_lines([b"[1]"])
    assert json.loads(out[0])["line"] == 3


def test_read_batches_yields_complete_lines(tmp_path):
    p = tmp_path / "x"
    p.write_bytes(b"a\nbb\n\nccc")
    with open(p, "rb") as f:
        got = [line for batch in read_batches(f, chunk=3) for line in batch]
    assert got == [b"a", b"bb", b"", b"ccc"]


def test_text_lines_and_byte_lines_agree():
    # serve and the fusion hand on str lines, plan hands on bytes (json.loads reads a BOM in
    # bytes only)
    lines = [line for line in corpus(600, seed=4) if not line.startswith("\ufeff".encode())]
    texts = [line.decode("utf-8", "surrogatepass") for line in lines]
    assert run(texts, True, 200) == run(lines, True, 200)


ODD_VALUES = [True, False, None, "0.1", [], {}, [1], 2 ** 64, 2 ** 64 - 1, 2 ** 63, -2 ** 63 - 1, 10 ** 25,
              1e20, -1e300, 0, -0.0, 1.0, 0.5, 3, 4, -1, 2 ** 31, 1e-300]
ANY_VALUE = st.one_of(st.sampled_from(ODD_VALUES), st.integers(-2 ** 70, 2 ** 70), st.floats(),
                      st.text(max_size=3), st.sampled_from(["gangue", "coal", "rock"]),
                      st.lists(st.integers(), max_size=2), st.integers(0, 5), st.floats(0.01, 0.4))
FIELDS = ("id", "class", "encoder", "lane", "x_m", "a_m", "b_m", "h_m")


@st.composite
def near_good(draw) -> dict:
    """A plannable coal or gangue detection with up to two fields changed to anything and maybe
    one left out."""
    record = json.loads(detection(**{"class": draw(st.sampled_from(["gangue", "coal"]))}))
    record.update(draw(st.dictionaries(st.sampled_from(FIELDS), ANY_VALUE, min_size=1, max_size=2)))
    for name in draw(st.sets(st.sampled_from(FIELDS), max_size=1)):
        del record[name]
    return record


@settings(max_examples=300, deadline=None)
@given(st.lists(near_good(), min_size=1, max_size=12), st.integers(1, 12))
def test_fast_path_agrees_on_any_values(records, chunk):
    # odd types and ranges in any field: whatever the bulk checks let through, or not, the
    # answer is the careful path's
    lines = [json.dumps(r).encode() for r in records]
    assert run(lines, True, chunk) == run(lines, False, chunk)


def test_plan_texts_write_odd_rows_by_json():
    # a row with an error is its error line; a row with a value json writes as NaN is json.dumps
    # of its record (no such plan comes out of the planner today: the guard is for any change)
    n = 3
    plans = Planner(CFG).plan(np.full(n, 0.1), np.full(n, 0.12), np.full(n, 0.08), np.full(n, 0.0),
                              np.arange(n, dtype=np.int64))
    force = plans.force_n.copy()
    force[1] = np.nan
    odd = replace(plans, force_n=force, error=[None, None, "why not"])
    texts = plan_texts(odd, ["a", "b", "c"], [0, 1, 2], [7, 8, 9])
    assert texts[0] == json.dumps({"id": "a", "lane": 0, **odd.record(0)})
    assert texts[1] == json.dumps({"id": "b", "lane": 1, **odd.record(1)}) and "NaN" in texts[1]
    assert texts[2] == error_line(9, "why not", "c", True)
