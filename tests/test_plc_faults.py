"""Faults against real processes on 127.0.0.1: `plc emulate` (the soft PLC) and `plc download
--wait`, S7 and Modbus TCP, through tests/fault_proxy.py (cut, delay, stall, replay) and a PLC
restart. Each case checks what issue 10 asks: no plan fired twice, every plan one fate line
(a record or `lost`), nothing that could still be blown lost, exit 1 exactly when a plan did not
fire as planned, one summary line per fate, no traceback. Processes are ended by PID."""
from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import time
from contextlib import contextmanager
from typing import Any, Iterator

import pytest

from fault_proxy import FaultProxy, modbus_write_at, s7_write_at
from flexsort_cli import COMMAND, ROOT
from host.transport import open_transport
from test_plc_emulate import LAYOUT, RATE

WI = LAYOUT.field("write_index").offset
PROTOCOLS = {"s7": "s7://127.0.0.1:{port}?db=100", "modbus": "modbus+tcp://127.0.0.1:{port}?unit=1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def emulate(protocol: str, port: int, *args: str) -> Iterator[dict[str, Any]]:
    """`plc emulate` on a fixed port (so that a restart takes the same one), ended by PID."""
    url = PROTOCOLS[protocol].format(port=port)
    proc = subprocess.Popen(COMMAND + ["plc", "emulate", "--listen", url, "--duration", "60", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    line = proc.stderr.readline()
    assert "listening on " in line, line + proc.stderr.read()
    out: dict[str, Any] = {"url": url, "proc": proc, "t0": time.monotonic()}
    try:
        yield out
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=15)
        out["records"] = [json.loads(x) for x in stdout.splitlines()]
        out["stderr"] = line + stderr


def header(url: str, name: str) -> int:
    """A header field, read by a client of its own."""
    with open_transport(url) as t:
        return int.from_bytes(t.read(LAYOUT.field(name).offset, 4), "big")


def encoder(url: str) -> int:
    with open_transport(url) as t:
        return int.from_bytes(t.read(LAYOUT.field("encoder").offset, 4), "big", signed=True)


def plan_lines(enc: int, leads_s: list[float], prefix: str = "p") -> list[str]:
    return [json.dumps({"id": f"{prefix}{k}", "class": "gangue", "lane": k % LAYOUT.lanes,
                        "fire_pulse": enc + round(lead * RATE), "port_mask": 1 << (k % 8), "blow_s": 0.01})
            for k, lead in enumerate(leads_s)]


def download(url: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(COMMAND + ["plc", "download", "--plc", url, "--wait", "--wait-timeout", "30", *args, "-"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)


def wait_for(cond: Any, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def all_fired(word: dict[str, str], *plcs: dict[str, Any], ids: list[str] | None = None) -> bool:
    """Every plan (of `ids`) fired; on a loaded machine a soft PLC that fell behind real time
    (overruns: scans dropped) may have found some late instead, never fired twice."""
    words = {w for i, w in word.items() if ids is None or i in ids}
    behind = sum(int(re.search(r"\((\d+) overruns", p["stderr"]).group(1)) for p in plcs)
    return words == {"fired"} or (behind > 0 and words <= {"fired", "late"})


def fates(stdout: str) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for line in stdout.splitlines():
        obj = json.loads(line)
        out.setdefault(obj["id"], []).append(obj)
    return out


def check(lines: list[str], proc: subprocess.Popen, stdout: str, stderr: str,
          plc_records: list[dict[str, Any]]) -> dict[str, str]:
    """The invariants of every case; the fate of each plan id."""
    assert "Traceback" not in stderr, stderr
    got = fates(stdout)
    ids = [json.loads(x)["id"] for x in lines]
    assert sorted(got) == sorted(ids), stderr  # every plan one fate line ...
    assert all(len(v) == 1 for v in got.values()), got  # ... and only one
    fired = {}
    for r in plc_records:  # what the PLC actually opened, by plan
        if "not_fired" not in r["flags"]:
            key = (r["lane"], r["fire_pulse"])
            fired[key] = fired.get(key, 0) + 1
    assert all(n == 1 for n in fired.values()), fired  # nothing fired twice
    word = {i: v[0]["outcome"] for i, v in got.items()}
    ok = all(w in ("fired", "clamped") for w in word.values())
    assert proc.returncode == (0 if ok else 1), stderr
    summary = {v[0].get("reason", v[0]["outcome"]) for v in got.values()}  # a loss is summed up by its reason
    for w in summary - {"fired"}:
        assert sum(line.startswith(f"flexsort: plc download: {w}: ") for line in stderr.splitlines()) == 1, stderr
    return word


@pytest.mark.parametrize("protocol", ["s7", "modbus"])
def test_a_cut_after_the_publish_took_effect_loses_nothing_and_duplicates_nothing(protocol):
    with emulate(protocol, free_port()) as em:
        proxy = FaultProxy(("127.0.0.1", int(em["url"].split(":")[2].split("?")[0])), protocol)
        url = PROTOCOLS[protocol].format(port=proxy.port)
        lines = plan_lines(encoder(em["url"]), [2.5 + 0.05 * k for k in range(12)])
        proxy.cut_after(3)  # the sync read, the entries, the publish: its answer never comes back
        proc = download(url)
        stdout, stderr = proc.communicate("\n".join(lines) + "\n", timeout=60)
        proxy.close()
    word = check(lines, proc, stdout, stderr, em["records"])
    assert proxy.cuts == 1 and "reconnected" in stderr
    assert all_fired(word, em)


def test_delayed_requests_still_fire_every_plan():
    with emulate("s7", free_port()) as em:
        proxy = FaultProxy(("127.0.0.1", int(em["url"].split(":")[2].split("?")[0])), "s7")
        proxy.delay_s = 0.05  # 50 ms each way a request waits, below plc.timeout_s
        lines = plan_lines(encoder(em["url"]), [5.0 + 0.1 * k for k in range(8)])
        proc = download(PROTOCOLS["s7"].format(port=proxy.port))
        stdout, stderr = proc.communicate("\n".join(lines) + "\n", timeout=60)
        proxy.close()
    word = check(lines, proc, stdout, stderr, em["records"])
    assert all_fired(word, em)


@pytest.mark.parametrize("protocol", ["s7", "modbus"])
def test_a_stall_beyond_the_watchdog_resends_what_is_ahead_and_names_what_was_lost(protocol):
    with emulate(protocol, free_port()) as em:
        proxy = FaultProxy(("127.0.0.1", int(em["url"].split(":")[2].split("?")[0])), protocol)
        enc = encoder(em["url"])
        t_enc = time.monotonic()
        far = plan_lines(enc, [9.0 + 0.1 * k for k in range(6)], "far")
        proc = download(PROTOCOLS[protocol].format(port=proxy.port))
        proc.stdin.write("\n".join(far) + "\n")
        proc.stdin.flush()
        wait_for(lambda: proxy.requests >= 4)  # connected and published
        proxy.stall(2.0)  # the next request is held 2 s: the host times out, the watchdog trips
        stalled_at = time.monotonic() - t_enc
        near = plan_lines(enc, [stalled_at + 0.4 + 0.02 * k for k in range(4)], "near")
        proc.stdin.write("\n".join(near) + "\n")  # due while the host cannot reach the PLC
        stdout, stderr = proc.communicate(timeout=60)
        proxy.close()
    word = check(far + near, proc, stdout, stderr, em["records"])
    assert proxy.stalls == 1
    assert all_fired(word, em, ids=[f"far{k}" for k in range(6)]), stderr  # cancelled by the trip, resent, fired
    assert all(word[f"near{k}"] != "fired" for k in range(4)), stderr  # due during the stall: named, not fired
    assert proc.returncode == 1


@pytest.mark.parametrize("protocol", ["s7", "modbus"])
def test_a_replayed_stale_publish_is_repaired_and_every_plan_fires_once(protocol):
    with emulate(protocol, free_port()) as em:
        proxy = FaultProxy(("127.0.0.1", int(em["url"].split(":")[2].split("?")[0])), protocol)
        proxy.capture(s7_write_at(WI) if protocol == "s7" else modbus_write_at(WI // 2))
        enc = encoder(em["url"])
        first, second = plan_lines(enc, [3.0 + 0.1 * k for k in range(5)], "a"), \
            plan_lines(enc, [3.6 + 0.1 * k for k in range(5)], "b")
        proc = download(PROTOCOLS[protocol].format(port=proxy.port))
        proc.stdin.write("\n".join(first) + "\n")
        proc.stdin.flush()
        wait_for(lambda: len(proxy.captured) >= 1)
        proc.stdin.write("\n".join(second) + "\n")
        proc.stdin.flush()
        wait_for(lambda: len(proxy.captured) >= 2)
        proxy.replay(proxy.captured[0])  # write_index of the first publish, again: backwards
        stdout, stderr = proc.communicate(timeout=60)
        proxy.close()
    word = check(first + second, proc, stdout, stderr, em["records"])
    # the host restores write_index at its next header read (the FB, scanning meanwhile, ignores
    # the backwards value and counts it in stale_writes, when a scan falls in between)
    assert proxy.replays == 1 and "a stale or replayed write moved it back" in stderr
    assert all_fired(word, em)


def test_a_replayed_old_ring_write_that_clobbers_a_slot_is_resent():
    sets = ["--set", "plc.ring_capacity=8"]
    with emulate("s7", free_port(), *sets) as em:
        proxy = FaultProxy(("127.0.0.1", int(em["url"].split(":")[2].split("?")[0])), "s7")
        proxy.capture(s7_write_at(LAYOUT.ring.offset))
        enc = encoder(em["url"])
        first, second = plan_lines(enc, [3.0 + 0.05 * k for k in range(8)], "a"), \
            plan_lines(enc, [3.5 + 0.05 * k for k in range(8)], "b")
        proc = download(PROTOCOLS["s7"].format(port=proxy.port), *sets)
        proc.stdin.write("\n".join(first) + "\n")
        proc.stdin.flush()
        wait_for(lambda: len(proxy.captured) >= 1 and header(em["url"], "read_index") >= 8)  # published, taken
        # the second batch's entries land in slots 0..7 again; the first batch's, replayed, overwrite
        # them just before the publish: the PLC rejects them (seq is not the ring index)
        proxy.replay_before(s7_write_at(WI), proxy.captured[0])
        time.sleep(0.3)
        proc.stdin.write("\n".join(second) + "\n")
        stdout, stderr = proc.communicate(timeout=60)
        proxy.close()
    word = check(first + second, proc, stdout, stderr, [r for r in em["records"] if "invalid" not in r["flags"]])
    assert proxy.replays == 1 and "overwrote its ring slot" in stderr
    assert all_fired(word, em)


@pytest.mark.parametrize("protocol", ["s7", "modbus"])
def test_a_plc_restart_resends_what_is_ahead_and_names_what_can_no_longer_be_blown(protocol):
    port = free_port()
    with emulate(protocol, port) as first_plc:
        enc = encoder(first_plc["url"])
        t_enc = time.monotonic()
        far = plan_lines(enc, [9.0 + 0.1 * k for k in range(6)], "far")
        proc = download(first_plc["url"])
        proc.stdin.write("\n".join(far) + "\n")
        proc.stdin.flush()
        wait_for(lambda: header(first_plc["url"], "write_index") >= 6)
        near = plan_lines(enc, [time.monotonic() - t_enc + 0.8 + 0.05 * k for k in range(4)], "near")
        proc.stdin.write("\n".join(near) + "\n")
        proc.stdin.flush()
        wait_for(lambda: header(first_plc["url"], "read_index") >= 10)  # published and taken, none due yet
        first_plc["proc"].send_signal(signal.SIGTERM)  # the PLC goes down with every plan pending
        first_plc["proc"].wait(timeout=15)
    time.sleep(1.5)  # the near plans fall due while it is down
    start = enc + round((time.monotonic() - t_enc) * RATE)  # the belt's counter went on
    with emulate(protocol, port, "--encoder-start", str(start)) as second_plc:
        stdout, stderr = proc.communicate(timeout=60)
    word = check(far + near, proc, stdout, stderr, first_plc["records"] + second_plc["records"])
    assert "restarted" in stderr
    assert all_fired(word, first_plc, second_plc, ids=[f"far{k}" for k in range(6)]), stderr  # resent
    assert all(word[f"near{k}"] == "lost" for k in range(4)), stderr  # reported by id, with the reason
    lost = [json.loads(x) for x in stdout.splitlines() if json.loads(x)["outcome"] == "lost"]
    assert all(o["reason"] == "restart" and "restarted" in o["why"] for o in lost)
    assert proc.returncode == 1
