"""HIL real-time mode: the host's real downloader over real S7 and Modbus TCP servers on loopback
(the soft PLC of `flexsort plc emulate`), against the same line in virtual time."""
from __future__ import annotations

import numpy as np
import pytest

from hil.harness import run
from hil.metrics import metrics, onset_floor_mm
from hil.realtime import run_realtime
from foundation.config import REPO_CONFIG, load_config

PAPER = REPO_CONFIG / "scenarios" / "paper.toml"
SETS = ["sim.duration_s=3", "feeder.gangue_fraction=0.6", "vision.depth_frames=false"]


@pytest.fixture(scope="module")
def fast():
    return run(load_config(PAPER, SETS), progress=False)


@pytest.mark.parametrize("listen", ["s7://127.0.0.1:0?db=100", "modbus+tcp://127.0.0.1:0?unit=1"])
def test_realtime_over_a_real_protocol_fires_what_virtual_time_fires(listen, fast):
    cfg = load_config(PAPER, SETS)
    rt = run_realtime(cfg, "rt", listen, progress=False)
    c = rt.counters
    planned = rt.plans.seq >= 0
    assert planned.sum() >= 8
    assert c["executed"] == planned.sum() and c["late"] == 0 and c["watchdog_trips"] == 0
    assert c["refused_writes"] == 0  # the host never wrote a PLC-owned byte
    assert c["fire_log_read"] == planned.sum() and c["fire_log_mismatch"] == 0  # read back through the protocol
    assert c["plc_overruns"] == 0
    # the same pieces, the same plans as in virtual time ...
    assert np.array_equal(planned, fast.plans.seq >= 0)
    assert np.array_equal(rt.plans.fire_pulse[planned], fast.plans.fire_pulse[planned])
    assert np.array_equal(rt.plans.port_mask[planned], fast.plans.port_mask[planned])
    # ... blown within a scan (and the valve's jitter) of the same moment
    scan_us = round(cfg.plc.scan_s * 1e6)
    d = np.abs(rt.air_on_us[planned] - fast.air_on_us[planned])
    assert d.max() <= scan_us + 2 * cfg.valves.jitter_s * 1e6 + 2
    m = metrics(rt)
    assert m["blow_onset_error_mm"]["p99"] <= onset_floor_mm(cfg) + 0.2
    assert m["sorting_performance"] == pytest.approx(metrics(fast)["sorting_performance"], abs=0.1)


def test_a_soft_plc_that_cannot_listen_is_one_line_naming_the_url(capsys):
    from tests.support.flexsort_cli import assert_user_error, flexsort_here

    line = assert_user_error(flexsort_here(capsys, "hil", "run", "paper", "--set", "sim.duration_s=1", "--realtime",
                                           "--no-progress", "--listen", "s7://no-such-host.invalid:0"),
                             "hil --realtime", "no-such-host.invalid")
    assert "cannot serve the soft PLC on s7://" in line
