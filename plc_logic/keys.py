"""Config keys of the PLC side ([plc])."""
from host.config import Key, positive

KEYS: list[Key] = [
    Key("plc", "scan_s", float, 0.001, "PLC scan time of the function block (s)", positive),
    Key("plc", "watchdog_s", float, 0.5, "all valves off when the host heartbeat has not changed for this long (s)", positive),
]
