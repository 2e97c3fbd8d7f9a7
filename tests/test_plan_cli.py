"""`flexsort plan` over real subprocesses: bad lines, order, streaming, and agreement with the
independent reference."""
from __future__ import annotations

import json
import select
import subprocess

import numpy as np
import pytest
from flexsort_cli import COMMAND, ROOT, assert_user_error, flexsort
from foundation.config import load_config
from reference_planner import RefLine, Unplannable

GOOD = {"id": "g", "class": "gangue", "encoder": 1000, "lane": 1, "x_m": 0.02,
        "a_m": 0.1, "b_m": 0.12, "h_m": 0.08}
PLAN_FIELDS = ["id", "lane", "posture", "mass_kg", "theta_deg", "x0_m", "force_n", "ports_exact",
               "ports", "ports_vertical", "ports_horizontal", "blow_s", "predicted_x_m",
               "saturated", "fire_pulse", "port_mask"]


def strict(line: str):
    """Parse one output line as strict JSON (no NaN/Infinity)."""
    def bad(c):
        raise AssertionError(f"non-JSON constant {c} in {line}")

    return json.loads(line, parse_constant=bad)


def detection(**kw) -> str:
    d = dict(GOOD)
    d.update(kw)
    return json.dumps({k: v for k, v in d.items() if v is not ...})


def plan_lines(lines: list[str], *args: str) -> list[dict]:
    proc = flexsort("plan", *args, stdin="".join(line + "\n" for line in lines))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    return [strict(line) for line in proc.stdout.splitlines()]


BAD_LINES = [
    # (line, id expected in the answer, words of the error)
    ('{"id": "x", "class": "gangue", "a_m": 0.1', False, ["not valid JSON"]),
    ("[1, 2, 3]", False, ["not a JSON object"]),
    ('"gangue"', False, ["not a JSON object"]),
    ("42", False, ["not a JSON object"]),
    ("[" * 100000 + "]" * 100000, False, ["JSON"]),
    (detection(h_m=...), True, ["missing", "h_m"]),
    (detection(id=...), False, ["missing", "id"]),
    (detection(**{"class": ...}), True, ["missing", "class"]),
    (detection(a_m="big"), True, ["a_m", "number"]),
    (detection(a_m=None), True, ["a_m", "number"]),
    (detection(a_m=True), True, ["a_m", "number"]),
    ('{"id": "n", "class": "gangue", "encoder": 1, "lane": 0, "x_m": 0, "a_m": NaN, "b_m": 0.1, "h_m": 0.1}',
     True, ["a_m", "finite"]),
    ('{"id": "i", "class": "gangue", "encoder": 1, "lane": 0, "x_m": Infinity, "a_m": 0.1, "b_m": 0.1, "h_m": 0.1}',
     True, ["x_m", "finite"]),
    ('{"id": "e", "class": "gangue", "encoder": 1, "lane": 0, "x_m": 0, "a_m": 0.1, "b_m": 1e999, "h_m": 0.1}',
     True, ["b_m"]),
    (detection(a_m=0), True, ["a_m", "outside"]),
    (detection(b_m=-0.05), True, ["b_m", "outside"]),
    (detection(h_m=0.31), True, ["h_m", "outside", "max_size_m"]),
    (detection(**{"class": "rock"}), True, ["class", "rock"]),
    (detection(**{"class": 7}), True, ["class"]),
    (detection(lane=4), True, ["lane", "4"]),
    (detection(lane=-1), True, ["lane"]),
    (detection(lane=1.5), True, ["lane", "integer"]),
    (detection(encoder=12.5), True, ["encoder", "integer"]),
    (detection(encoder="123"), True, ["encoder", "integer"]),
    (detection(encoder=True), True, ["encoder", "integer"]),
    (detection(encoder=float("nan")), True, ["encoder", "integer"]),
    (detection(x_m=1e9), True, ["x_m", "fire pulse", "32-bit"]),
    ('{"id": "c", "class": "coal"}', True, ["lane"]),
    ('{"id": "c", "class": "coal", "lane": true}', True, ["lane", "integer"]),
    ('{"class": "coal", "lane": 0}', False, ["missing", "id"]),
    (detection(**{"class": None}), True, ["class", "None"]),
    ('{"id": "c", "class": "coal", "lane": 9}', True, ["lane", "9"]),
]


@pytest.fixture(scope="module")
def bad_stream() -> list[dict]:
    """One `flexsort plan` run over: good, bad0, good, bad1, good, ... (each bad line between
    two good ones)."""
    lines = [detection(id="first")]
    for k, (bad, _, _) in enumerate(BAD_LINES):
        lines += [bad, detection(id=f"after{k}")]
    return plan_lines(lines)


@pytest.mark.parametrize("k", range(len(BAD_LINES)), ids=[f"bad{k}" for k in range(len(BAD_LINES))])
def test_bad_line_gets_an_error_and_the_next_line_is_planned(bad_stream, k):
    _, has_id, words = BAD_LINES[k]
    assert len(bad_stream) == 1 + 2 * len(BAD_LINES)
    before, err, after = bad_stream[2 * k: 2 * k + 3]
    assert "error" not in before
    assert err["line"] == 2 * k + 2
    assert ("id" in err) == has_id
    assert set(err) == ({"id", "line", "error"} if has_id else {"line", "error"})
    for w in words:
        assert w in err["error"], (w, err["error"])
    assert after["id"] == f"after{k}" and list(after) == PLAN_FIELDS


def test_invalid_utf8_line_is_an_error(tmp_path):
    p = tmp_path / "d.jsonl"
    p.write_bytes(detection(id="a").encode() + b"\n\xff\xfe{\n" + detection(id="b").encode() + b"\n")
    proc = flexsort("plan", p)
    assert proc.returncode == 0, proc.stderr
    out = [strict(line) for line in proc.stdout.splitlines()]
    assert [o.get("id") for o in out] == ["a", None, "b"]
    assert out[1]["line"] == 2 and "error" in out[1]


def test_unplannable_gangue_is_an_error_line():
    # target 0.52 m: a flat piece (h0 small) still needs a blow, a 0.25 m tall one lands there unblown
    out = plan_lines([detection(id="flat", h_m=0.02), detection(id="tall", h_m=0.25, a_m=0.25, b_m=0.25),
                      detection(id="next")], "--set", "geometry.target_m=0.52")
    assert "error" not in out[0]
    assert out[1]["id"] == "tall" and out[1]["line"] == 2 and "without a blow" in out[1]["error"]
    assert "error" not in out[2]


def test_coal_line_answer():
    out = plan_lines(['{"id": 17, "class": "coal", "lane": 3, "encoder": 5}'])
    assert out == [{"id": 17, "lane": 3, "class": "coal"}]


def test_one_out_line_per_in_line_in_order():
    rng = np.random.default_rng(3)
    lines, kinds = [], []
    for k in range(600):
        r = rng.random()
        if r < 0.2:
            lines.append(json.dumps({"id": k, "class": "coal", "lane": int(rng.integers(0, 4))}))
            kinds.append("coal")
        elif r < 0.3:
            lines.append(detection(id=k, a_m=-1.0))
            kinds.append("error")
        elif r < 0.35:
            lines.append("not json " + str(k))
            kinds.append("error-noid")
        else:
            a, b, h = rng.uniform(0.03, 0.3, 3)
            lines.append(detection(id=k, a_m=a, b_m=b, h_m=h, lane=int(rng.integers(0, 4))))
            kinds.append("plan")
    out = plan_lines(lines)
    assert len(out) == len(lines)
    for k, (o, kind) in enumerate(zip(out, kinds)):
        if kind == "error-noid":
            assert o == {"line": k + 1, "error": o["error"]}
            continue
        assert o["id"] == k
        if kind == "coal":
            assert o["class"] == "coal"
        elif kind == "error":
            assert o["line"] == k + 1 and "error" in o
        else:
            assert list(o) == PLAN_FIELDS


def test_blank_lines_are_skipped_but_counted():
    out = plan_lines([detection(id="a"), "", "   ", "{bad"])
    assert [o.get("id") for o in out] == ["a", None]
    assert out[1]["line"] == 4


def test_file_and_stdin_agree_and_last_line_needs_no_newline(tmp_path):
    sample = ROOT / "config" / "samples" / "detections.jsonl"
    by_file = flexsort("plan", sample)
    by_stdin = flexsort("plan", "-", stdin=sample.read_text())
    assert by_file.returncode == by_stdin.returncode == 0
    assert by_file.stdout == by_stdin.stdout
    n_in = sum(1 for line in sample.read_text().splitlines() if line.strip())
    assert len(by_file.stdout.splitlines()) == n_in
    proc = flexsort("plan", stdin=detection(id="last"))  # no trailing newline
    assert strict(proc.stdout)["id"] == "last"


def test_input_file_that_cannot_be_opened(tmp_path):
    assert_user_error(flexsort("plan", tmp_path / "none.jsonl"), "none.jsonl")


def test_summary_table():
    proc = flexsort("plan", "--summary", ROOT / "config" / "samples" / "detections.jsonl")
    assert proc.returncode == 0, proc.stderr
    assert "gangue planned" in proc.stdout and "saturated plans" in proc.stdout


def test_fire_pulse_wraps_as_signed_32_bit():
    # default line, a = b = h = 0.1, x_m = 0.1: 17000 pulses ahead (worked in test_planner.py)
    out = plan_lines([detection(id=1, encoder=2 ** 31 - 10000, x_m=0.1, a_m=0.1, b_m=0.1, h_m=0.1),
                      detection(id=2, encoder=-5, x_m=0.1, a_m=0.1, b_m=0.1, h_m=0.1)])
    assert out[0]["fire_pulse"] == -2 ** 31 + 7000
    assert out[1]["fire_pulse"] == 16995


@pytest.mark.parametrize("speed,angle", [(1.0, None), (1.9, 55.0), (2.6, None), (2.3, 35.0)])
def test_cli_plans_match_the_reference(speed, angle):
    sets = [f"belt.speed_mps={speed}", "geometry.target_m=1.2"]
    if angle is not None:
        sets.append(f"nozzles.angle_deg={angle}")
    cfg = load_config(None, sets)
    ref = RefLine.from_config(cfg)
    rng = np.random.default_rng(int(speed * 100))
    dets = []
    for k in range(60):
        a, b, h = (float(v) for v in rng.uniform(0.02, 0.3, 3))
        dets.append({"id": k, "class": "gangue", "encoder": int(rng.integers(-2 ** 31, 2 ** 31)),
                     "lane": k % 4, "x_m": float(rng.uniform(-0.1, 0.1)), "a_m": a, "b_m": b, "h_m": h})
    args = [x for s in sets for x in ("--set", s)]
    out = plan_lines([json.dumps(d) for d in dets], *args)
    saturated = 0
    for d, o in zip(dets, out):
        try:
            want = ref.plan(d["a_m"], d["b_m"], d["h_m"], d["x_m"], d["encoder"])
        except Unplannable:
            assert "error" in o
            continue
        saturated += want["saturated"]
        for key, value in want.items():
            if key == "fire_pulse":
                assert (o[key] - value + 1) % 2 ** 32 <= 2
            elif isinstance(value, float):
                assert o[key] == pytest.approx(value, rel=1e-5), key
            else:
                assert o[key] == value, key
    assert saturated > 0  # the large pieces cannot reach 1.2 m within the longest blow


def test_a_lone_line_is_answered_while_the_pipe_stays_open():
    proc = subprocess.Popen(COMMAND + ["plan"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=ROOT)
    try:
        for k in range(3):
            proc.stdin.write((detection(id=f"lone{k}") + "\n").encode())
            proc.stdin.flush()
            ready, _, _ = select.select([proc.stdout], [], [], 30)
            assert ready, "no answer while stdin is still open: plan does not stream"
            line = proc.stdout.readline()
            assert strict(line.decode())["id"] == f"lone{k}"
        assert proc.poll() is None  # still running, waiting for more input
    finally:
        proc.stdin.close()
        assert proc.wait(30) == 0
        proc.stdout.close()
        proc.stderr.close()


def test_help_of_every_planner_command():
    for cmd in ("plan", "config", "calibrate", "angle"):
        proc = flexsort(cmd, "--help")
        assert proc.returncode == 0 and "usage: flexsort " + cmd in proc.stdout, cmd
        assert "example" in proc.stdout or cmd == "config", cmd  # something to type


def test_angle_command():
    proc = flexsort("angle", "--json", "--speed", "1.4", "--speed", "1.0",
                    "--set", "geometry.nozzle_x_m=0.1008", "--set", "geometry.nozzle_y_m=0.2437")
    assert proc.returncode == 0, proc.stderr
    recs = [strict(line) for line in proc.stdout.splitlines()]
    assert recs[0]["angle_deg"] == pytest.approx(44.0) and recs[0]["angle_source"] == "eq. (4)"
    assert recs[0]["optimum_deg"] == pytest.approx(41.0, abs=0.3)  # Table 2, theoretical, 1.4 m/s
    assert recs[1]["angle_deg"] == pytest.approx(30.0) and recs[1]["optimum_deg"] == pytest.approx(27.0, abs=0.3)
    fixed = strict(flexsort("angle", "--json", "--set", "nozzles.angle_deg=38").stdout)
    assert fixed["angle_deg"] == 38.0 and fixed["angle_source"] == "nozzles.angle_deg"
    text = flexsort("angle", "--speed", "1.0", "--set", "geometry.nozzle_x_m=0.3",
                    "--set", "geometry.nozzle_y_m=0.4")  # a nozzle above the 1 m/s trajectory
    assert text.returncode == 0 and "not below the free-flight trajectory" in text.stdout
    assert_user_error(flexsort("angle", "--speed", "3.0"), "3.0", "nozzles.angle_deg")
    assert_user_error(flexsort("angle", "--speed", "0"), "--speed")
