"""`flexsort serve`: detections over TCP (and stdin) → plans → the soft PLC → fire log out."""
from __future__ import annotations

import json
import signal
import socket
import subprocess
import time

from tests.support.flexsort_cli import COMMAND, ROOT, assert_user_error, flexsort
from test_plc_emulate import PER_SCAN, BareS7, detections, emulator


def test_serve_plans_downloads_and_reports_each_blow_over_tcp():
    with emulator("s7://127.0.0.1:0?db=100") as em:
        bare = BareS7(em["url"])
        serve = subprocess.Popen(COMMAND + ["serve", "--plc", em["url"], "--listen", "127.0.0.1:0"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        try:
            line = serve.stderr.readline()
            assert "listening for detections on" in line, line
            port = int(line.rsplit(":", 1)[1])
            dets = detections(lambda: bare.get("encoder"), lead_s=1.5)
            with socket.create_connection(("127.0.0.1", port)) as conn:  # two connections, split lines
                text = "".join(json.dumps(d) + "\n" for d in dets[:3]) + "not json\n"
                conn.sendall(text[:50].encode())
                time.sleep(0.05)
                conn.sendall(text[50:].encode())
            with socket.create_connection(("127.0.0.1", port)) as conn:
                conn.sendall("".join(json.dumps(d) + "\n" for d in dets[3:]).encode())
            plans = {json.loads(p)["id"]: json.loads(p) for p in
                     flexsort("plan", "-", stdin="".join(json.dumps(d) + "\n" for d in dets)).stdout.splitlines()}
            outcomes = [json.loads(serve.stdout.readline()) for _ in range(4)]
        finally:
            serve.send_signal(signal.SIGTERM)
            _, err = serve.communicate(timeout=15)
    assert serve.returncode == 0, err
    for o in outcomes:
        p = plans[o["id"]]
        assert o["outcome"] == "fired" and o["fire_pulse"] == p["fire_pulse"] and o["lane"] == p["lane"]
        assert 0 <= o["on_pulse"] - p["fire_pulse"] < PER_SCAN + 1
    assert sorted(o["id"] for o in outcomes) == sorted(k for k, p in plans.items() if "fire_pulse" in p)
    assert "not valid JSON" in err and "published 4 plans; skipped 1 coal, 1 error" in err


def test_serve_from_stdin_drains_the_fire_log_and_exits_1_naming_what_did_not_fire():
    with emulator("s7://127.0.0.1:0?db=100") as em:
        bare = BareS7(em["url"])
        dets = detections(bare.get("encoder") - 10_000, lead_s=0.0)  # already past: late, logged
        proc = flexsort("serve", "--plc", em["url"], stdin="".join(json.dumps(d) + "\n" for d in dets))
    assert proc.returncode == 1, proc.stderr  # plans that did not fire as planned
    outcomes = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(outcomes) == 4 and all(o["outcome"] == "late" and o["flags"] == ["late", "not_fired"]
                                      for o in outcomes)
    summary = [line for line in proc.stderr.splitlines() if "late: " in line]
    assert len(summary) == 1 and "4 plans" in summary[0] and all(repr(o["id"]) in summary[0] for o in outcomes)
    assert "Traceback" not in proc.stderr


def test_serve_usage_errors():
    assert_user_error(flexsort("serve", "--plc", "ftp://x", stdin=""), "scheme")
    assert_user_error(flexsort("serve", "--plc", "s7://127.0.0.1:1", "--listen", "nope", stdin=""), "--listen")
