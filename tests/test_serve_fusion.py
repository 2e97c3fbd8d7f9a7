"""`flexsort serve` fed the two camera streams (NIR lines + depth frames) instead of fused
detections: rendered frames of known pieces in, plans in the soft PLC's data block out, read
back by a bare S7 client through the layout JSON alone and checked against plans of the truth."""
from __future__ import annotations

import io
import json
import os
import queue
import signal
import socket
import struct
import subprocess
import threading
import time

import numpy as np

from flexsort_cli import COMMAND, ROOT, assert_user_error, flexsort, flexsort_here
from host.fusion.frame_io import stream_frames, write_record
from hil.scene_render import DepthRenderer, make_scene
from host.line_feed import Feed
from host.plan_stream import LinePlanner
from host.planner import Planner
from plc_logic.layout import S7_TYPES
from test_plc_emulate import CFG, DOC, RATE, BareS7, emulator

PPM = CFG.encoder.pulses_per_m
LEAD_S = 0.4  # the first camera event this long after the PLC's encoder when the scene is made


def scene(seed: int):
    """A short 1.4 m/s feed (touching pieces among them) and its camera events, frames rendered
    from the truth; encoders from 0 (shifted onto the PLC's belt when sent)."""
    sc = make_scene(CFG, n=10, touching=0.3, fps=10, seed=seed)
    return sc, list(sc.events(DepthRenderer(CFG, noise_m=0.001, seed=seed, dtype=np.uint16)))


def shift_to(encoder_now: int, events: list) -> int:
    """The encoder shift that puts the first camera event LEAD_S of belt travel after `encoder_now`."""
    return encoder_now + int(LEAD_S * RATE) - events[0][2]


def truth_plans(sc, shift: int) -> dict[str, dict]:
    """The plan of each gangue from its true box, height and centre at its NIR encoder."""
    lines = []
    for det in sc.nir:
        p = sc.truth()[det["id"]]
        if p.cls == "gangue":
            lines.append(json.dumps({"id": p.id, "class": "gangue", "encoder": det["encoder"] + shift,
                                     "lane": p.lane(CFG.belt.lane_width_m, CFG.belt.lanes),
                                     "x_m": p.x_at(det["encoder"], PPM), "a_m": p.box_a_m,
                                     "b_m": p.box_b_m, "h_m": p.h_m}))
    return {r["id"]: r for r in map(json.loads, LinePlanner(Planner(CFG)).plan_lines(lines))}


def ring_entry(bare: BareS7, seq: int) -> dict:
    """Plan-ring entry `seq` as the layout JSON says it lies in the data block."""
    ring = DOC["plan_ring"]
    raw = bare.c.db_read(bare.db, ring["offset"] + (seq % ring["capacity"]) * ring["stride"], ring["stride"])
    return {f["name"]: struct.unpack_from(">" + S7_TYPES[f["type"]][1], raw, f["offset"])[0] for f in ring["fields"]}


def check_plans(bare: BareS7, sc, shift: int, outcomes: list[dict]) -> None:
    """One fired entry per gangue, none for coal; each entry in the data block is the plan of
    the true piece: same lane, fire pulse within 5 mm of belt, impulse (ports x duration) within 15 %."""
    truth = truth_plans(sc, shift)
    assert sorted(o["id"] for o in outcomes) == sorted(truth), (sorted(o["id"] for o in outcomes), sorted(truth))
    for o in outcomes:
        e, t = ring_entry(bare, o["seq"]), truth[o["id"]]
        assert e["seq"] == o["seq"] and e["fire_pulse"] == o["fire_pulse"] and e["port_mask"] == o["port_mask"]
        assert o["outcome"] == "fired", o
        assert e["lane"] == t["lane"], (o["id"], e, t)
        assert abs(e["fire_pulse"] - t["fire_pulse"]) <= 0.005 * PPM, (o["id"], e, t)
        impulse = bin(e["port_mask"]).count("1") * e["duration_us"] * 1e-6
        assert abs(impulse / (t["ports"] * t["blow_s"]) - 1) <= 0.15, (o["id"], e, t)


def nir_text(obj: dict) -> bytes:
    return (json.dumps(obj) + "\n").encode()


def frame_bytes(frame: np.ndarray, encoder: int, ident) -> bytes:
    buf = io.BytesIO()
    write_record(buf, frame, encoder, ident)
    return buf.getvalue()


BAD_BOX = {"id": "bad-box", "class": "gangue", "x_m": 0.05, "y_m": 0.2, "a_m": 0.5, "b_m": 0.1}
BROKEN_RECORD = b'{"encoder": oops}\n\x00\x01 not a header \xff\n'  # the reader resynchronises after it


def with_bad_input(events: list, shift: int) -> list[tuple[str, bytes, int]]:
    """(stream, bytes, encoder) to send, encoders shifted: the scene with a bad NIR line, a NIR
    box too large, a frame of the wrong shape and a broken frame record in the middle."""
    out, nir, frames = [], 0, 0
    for kind, obj, enc in events:
        enc += shift
        if kind == "nir":
            out.append(("nir", nir_text({**obj, "encoder": enc}), enc))
            nir += 1
            if nir == 3:
                out.append(("nir", b"not json\n", enc))
                out.append(("nir", nir_text({**BAD_BOX, "encoder": enc}), enc))
        else:
            out.append(("frames", frame_bytes(obj, enc, f"f{frames}"), enc))
            frames += 1
            if frames == 4:
                out.append(("frames", frame_bytes(np.zeros((3, 3), np.uint16), enc + 1, "tiny"), enc + 1))
                out.append(("frames", BROKEN_RECORD, enc + 1))
    return out


def assert_bad_input_reported(err: str) -> None:
    assert "Traceback" not in err
    lines = err.splitlines()
    for needle in ("not valid JSON", "a_m: 0.5 m is outside", "frame tiny", "bad record header"):
        hits = [line for line in lines if needle in line]
        assert len(hits) == 1 and hits[0].startswith("flexsort: serve: "), (needle, err)
    assert "shape (3, 3)" in err


def test_serve_fuses_live_camera_streams_over_tcp_into_the_plc():
    sc, events = scene(seed=3)
    gangue = sum(p.cls == "gangue" for p in sc.pieces)
    with emulator("s7://127.0.0.1:0?db=100") as em:
        bare = BareS7(em["url"])
        serve = subprocess.Popen(COMMAND + ["serve", "--plc", em["url"], "--nir", "tcp://127.0.0.1:0",
                                            "--frames", "tcp://127.0.0.1:0"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        try:
            head = [serve.stderr.readline() for _ in range(3)]
            ports = {("nir" if "NIR" in line else "frames"): int(line.rsplit(":", 1)[1])
                     for line in head if "listening for" in line}
            assert len(ports) == 2 and "connected to" in head[2], head
            out: queue.Queue = queue.Queue()
            threading.Thread(target=lambda: [out.put(json.loads(x)) for x in serve.stdout], daemon=True).start()
            socks = {k: socket.create_connection(("127.0.0.1", p)) for k, p in ports.items()}
            t0, e0 = time.monotonic(), bare.get("encoder")
            shift = shift_to(e0, events)
            for stream, data, enc in with_bad_input(events, shift):  # as the cameras would: in belt time
                time.sleep(max(0.0, t0 + (enc - e0) / RATE - time.monotonic()))
                socks[stream].sendall(data)
            outcomes, deadline = [], time.monotonic() + 10
            while len(outcomes) < gangue and time.monotonic() < deadline:  # fused, planned, fired live
                try:
                    outcomes.append(out.get(timeout=0.2))
                except queue.Empty:
                    pass
            for s in socks.values():
                s.close()
            serve.send_signal(signal.SIGTERM)
            serve.wait(timeout=15)
            err = "".join(head) + serve.stderr.read()
            time.sleep(0.1)
            while not out.empty():
                outcomes.append(out.get())
            check_plans(bare, sc, shift, outcomes)
        finally:
            if serve.poll() is None:
                serve.kill()
    assert serve.returncode == 0, err
    assert_bad_input_reported(err)
    stats = json.loads(err.split("fusion: ", 1)[1].splitlines()[0])
    assert stats["matched"] == len(sc.pieces) and stats["nir_only"] == 0, stats
    assert stats["frame_errors"] == 2 and stats["nir_errors"] == 2, stats


def test_serve_replays_a_nir_file_and_a_frame_stream_on_stdin_and_drains(tmp_path):
    sc, events = scene(seed=11)
    gangue = sum(p.cls == "gangue" for p in sc.pieces)
    with emulator("s7://127.0.0.1:0?db=100") as em:
        bare = BareS7(em["url"])
        shift = shift_to(bare.get("encoder"), events)
        sent = with_bad_input(events, shift)
        nir = tmp_path / "nir.jsonl"
        nir.write_bytes(b"".join(data for stream, data, _ in sent if stream == "nir"))
        frames = b"".join(data for stream, data, _ in sent if stream == "frames")
        proc = subprocess.run(COMMAND + ["serve", "--plc", em["url"], "--nir", str(nir), "--frames", "-"],
                              input=frames, capture_output=True, cwd=ROOT, timeout=30)
        err = proc.stderr.decode()
        assert proc.returncode == 0, err
        check_plans(bare, sc, shift, [json.loads(line) for line in proc.stdout.decode().splitlines()])
    assert_bad_input_reported(err)
    assert f"published {gangue} plans; skipped {len(sc.pieces) - gangue} coal" in err


def test_frame_stream_reader_resynchronises_after_a_broken_record():
    frames = [np.full((4, 5), k, np.uint16) for k in range(3)]
    data = (frame_bytes(frames[0], 10, "a") + BROKEN_RECORD + b"garbage\n" + frame_bytes(frames[1], 20, "b")
            + frame_bytes(frames[2], 30, "c")[:-7])  # the last array cut short
    items = list(stream_frames(io.BytesIO(data)))
    assert [(i.id, i.encoder, i.error is None) for i in items] == [
        ("a", 10, True), (2, None, False), ("b", 20, True), ("c", 30, False)]
    assert "bad record header" in items[1].error and "ended inside an array" in items[3].error
    assert np.array_equal(items[2].array, frames[1])


def test_serve_camera_usage_errors(tmp_path, capsys):
    url = "s7://127.0.0.1:1?db=100"
    for args, words in (
            (["--nir", "-"], ["--nir and --frames go together"]),
            (["--nir", "-", "--frames", "-"], ["both be stdin"]),
            (["--nir", "tcp://nowhere", "--frames", str(tmp_path)], ["--nir 'tcp://nowhere'", "tcp://127.0.0.1:5601"]),
            (["--listen", "127.0.0.1:0", "--nir", "-", "--frames", str(tmp_path)], ["--listen"]),
            (["--nir", str(tmp_path / "missing.jsonl"), "--frames", str(tmp_path)], ["cannot open NIR detections"])):
        assert_user_error(flexsort_here(capsys, "serve", "--plc", url, *args), *words)
    help_text = flexsort("serve", "--help").stdout
    assert "--nir FILE|-|tcp://HOST:PORT" in help_text and "--frames DIR|FILE|-|tcp://HOST:PORT" in help_text


# --- line_feed.Feed: the merge by encoder behind both commands, on real files and pipes ---------
def ints(stream):
    return (int(line) for line in stream)


def test_feed_merges_replayed_files_in_key_order_even_with_a_slow_reader(tmp_path):
    (tmp_path / "a").write_text("".join(f"{k}\n" for k in range(0, 40, 2)))
    (tmp_path / "b").write_text("".join(f"{k}\n" for k in (1, 3, 3, 9, 21, 39, 50)))

    def slow(stream):
        for k in ints(stream):
            time.sleep(0.005)
            yield k

    feed = Feed()
    feed.source("a", ints, key=int).add_stream(open(tmp_path / "a", "rb"))
    feed.source("b", slow, key=int).add_stream(open(tmp_path / "b", "rb"))
    got = [k for _, k in feed.events(lambda: None, 0.01, wait_s=0.0001)]  # files: wait_s does not apply
    assert got == sorted(list(range(0, 40, 2)) + [1, 3, 3, 9, 21, 39, 50])


def test_feed_live_stream_waits_at_most_wait_s_for_a_quiet_one_then_not_until_it_speaks():
    wait_s = 0.4
    (ra, wa), (rb, wb) = os.pipe(), os.pipe()
    feed = Feed()
    feed.source("a", ints, key=int).add_stream(os.fdopen(ra, "rb"))
    feed.source("b", ints, key=int).add_stream(os.fdopen(rb, "rb"))
    written = {}

    def cameras():
        for at, fd, k in ((0.0, wa, 5), (0.8, wa, 6), (1.1, wb, 3), (1.4, wa, 7)):
            time.sleep(max(0.0, t0 + at - time.monotonic()))
            written[k] = time.monotonic()
            os.write(fd, f"{k}\n".encode())
        time.sleep(max(0.0, t0 + 2.0 - time.monotonic()))
        os.close(wb)
        os.close(wa)

    ticks = []
    t0 = time.monotonic()
    threading.Thread(target=cameras, daemon=True).start()
    got = [(k, time.monotonic()) for _, k in feed.events(lambda: ticks.append(1), 0.05, wait_s)]
    assert [k for k, _ in got] == [5, 6, 3, 7]
    delay = {k: t - written[k] for k, t in got}
    assert delay[5] >= wait_s - 0.02 and delay[7] >= wait_s - 0.02  # held for the quiet stream b ...
    assert delay[6] < wait_s * 0.75  # ... which then holds nothing back until it delivers (3)
    assert len(ticks) >= 10  # kept ticking while quiet


def test_feed_close_hands_on_what_has_arrived_in_key_order():
    (ra, wa), (rb, wb) = os.pipe(), os.pipe()
    feed = Feed()
    feed.source("a", ints, key=int).add_stream(os.fdopen(ra, "rb"))
    feed.source("b", ints, key=int).add_stream(os.fdopen(rb, "rb"))
    os.write(wa, b"1\n2\n")
    os.write(wb, b"3\n4\n")  # held: a is open and has not passed 3 (wait_s None: as long as it takes)
    t0 = time.monotonic()
    threading.Timer(0.3, feed.close).start()
    got = [(k, time.monotonic() - t0) for _, k in feed.events(lambda: None, 0.05, wait_s=None)]
    assert [k for k, _ in got] == [1, 2, 3, 4]  # nothing that had arrived is lost
    assert got[1][1] < 0.25 <= got[2][1]
    os.close(wa)
    os.close(wb)
