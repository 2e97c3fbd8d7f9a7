"""Config keys of the PLC side ([plc]): the data block's sizes, the function block's parameters,
and how the host talks to the PLC."""
from __future__ import annotations


from foundation.errors import ConfigError
from foundation.config import Config, between, key, positive, section, validator



@section("plc")
class Plc:
    """[plc]"""

    scan_s: float = key(0.001, "PLC scan time of the function block (s)", positive)
    watchdog_s: float = key(0.5, "all valves off when the host heartbeat has not changed for this long (s)", positive)
    ring_capacity: int = key(128, "plan ring entries in the data block (host writes, PLC takes)", between(1, 4096))
    fire_log_capacity: int = key(256, "fire-log records in the data block (a ring the PLC overwrites)", between(1, 4096))
    pending_capacity: int = key(128, "pending-table slots of the function block (taken entries waiting or blowing; kept in the data block)", between(1, 1024))
    late_tolerance_s: float = key(0.002, "an entry reached later than this plus one scan after its pulse is skipped as late, never fired (s of belt travel; the PLC compares ceil((late_tolerance_s + scan_s)·belt.speed_mps·encoder.pulses_per_m) pulses)", positive)
    max_duration_s: float = key(0.1, "the function block clamps every blow to this duration (s)", positive)
    db_number: int = key(100, "S7 data-block number, when the s7:// URL has no db=", between(1, 65535))
    heartbeat_s: float = key(0.1, "host heartbeat period: the host bumps host_heartbeat at least this often (s)", positive)
    ring_full_timeout_s: float = key(2.0, "a download waits this long on a full plan ring, then fails with an error (s)", positive)
    reconnect_timeout_s: float = key(5.0, "the host retries a lost PLC connection this long before it gives up (s)", positive)
    timeout_s: float = key(1.0, "timeout of one protocol request (s)", positive)
    poll_s: float = key(0.01, "fire-log polling period of `plc download --wait` and `serve` (s)", positive)
    simulate_encoder: bool = key(False, "the program of `plc export --lang openplc` advances its own encoder at belt.speed_mps·encoder.pulses_per_m from its clock instead of reading %IW0/%IW1 (running without hardware)")
    client_idle_s: float = key(60.0, "`plc emulate` closes a client connection that sent nothing for this long (s; a host polls or beats far more often)", positive)


@validator
def check_plc(cfg: Config) -> None:
    """Cross-key checks of [plc]."""
    p = cfg.plc
    if p.heartbeat_s * 2 > p.watchdog_s:
        raise ConfigError(f"plc.heartbeat_s: must be at most half of plc.watchdog_s ({p.watchdog_s} s) "
                          f"(got {p.heartbeat_s})")
    if p.scan_s * 2 > p.watchdog_s:
        raise ConfigError(f"plc.scan_s: must be at most half of plc.watchdog_s ({p.watchdog_s} s) (got {p.scan_s})")
    if p.max_duration_s * 1e6 >= 2 ** 31:
        raise ConfigError(f"plc.max_duration_s: must be below 2147 s (got {p.max_duration_s})")
    from plc_logic.layout import Layout  # late: the layout module imports the config

    Layout.from_config(cfg)  # raises ConfigError when the data block would not fit
