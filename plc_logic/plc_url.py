"""PLC URLs: `s7://HOST[:PORT]?rack=0&slot=1&db=N`, `modbus+tcp://HOST[:PORT]?unit=1&base=0`,
`modbus+rtu://DEVICE?baud=115200&unit=1&base=0&parity=N&stopbits=1` (DEVICE: /dev/ttyUSB0 as
`modbus+rtu:///dev/ttyUSB0` or `modbus+rtu://dev/ttyUSB0`, or COM3)."""
from __future__ import annotations

import re
from dataclasses import dataclass
from urllib.parse import parse_qsl, urlsplit

# scheme: (default port, {param: (default, low, high)}); a None default (s7's db) is the caller's `default_db`
SCHEMES: dict[str, tuple[int | None, dict[str, tuple[int | None, int, int]]]] = {
    "s7": (102, {"rack": (0, 0, 7), "slot": (1, 0, 31), "db": (None, 1, 65535)}),
    "modbus+tcp": (502, {"unit": (1, 0, 255), "base": (0, 0, 65535)}),
    "modbus+rtu": (None, {"baud": (115200, 50, 4000000), "unit": (1, 1, 247), "base": (0, 0, 65535),
                          "stopbits": (1, 1, 2), "bytesize": (8, 5, 8)}),
}
PARITY = ("N", "E", "O")


class UrlError(ValueError):
    """A PLC URL that cannot be used; the message says what is wrong."""


@dataclass(frozen=True)
class PlcUrl:
    scheme: str
    host: str  # host name / address, or the serial device
    port: int | None
    params: tuple[tuple[str, int | str], ...]

    def get(self, name: str) -> int | str:
        return dict(self.params)[name]

    def __str__(self) -> str:
        where = self.host if self.port is None else f"{self.host}:{self.port}"
        query = "&".join(f"{k}={v}" for k, v in self.params)
        return f"{self.scheme}://{where}" + (f"?{query}" if query else "")


def parse_url(text: str, default_db: int = 1) -> PlcUrl:
    """Parse and check a PLC URL; `default_db` is the S7 DB when the URL has no db=."""
    try:
        parts = urlsplit(text.strip())
    except ValueError as e:
        raise UrlError(f"{text!r}: not a URL ({e})") from None
    scheme = parts.scheme.lower()
    if scheme not in SCHEMES:
        raise UrlError(f"{text!r}: unknown scheme {parts.scheme!r}; use s7://, modbus+tcp:// or modbus+rtu://")
    default_port, spec = SCHEMES[scheme]
    query = dict(parse_qsl(parts.query, keep_blank_values=True))
    params: dict[str, int | str] = {}
    for name, value in query.items():
        if name == "parity" and scheme == "modbus+rtu":
            if value.upper() not in PARITY:
                raise UrlError(f"{text!r}: parity must be N, E or O (got {value!r})")
            params[name] = value.upper()
            continue
        if name not in spec:
            known = ", ".join(list(spec) + (["parity"] if scheme == "modbus+rtu" else []))
            raise UrlError(f"{text!r}: unknown parameter {name!r} (known: {known})")
        default, lo, hi = spec[name]
        try:
            v = int(value, 0)
        except ValueError:
            raise UrlError(f"{text!r}: {name} must be an integer (got {value!r})") from None
        if not lo <= v <= hi:
            raise UrlError(f"{text!r}: {name} must be within [{lo}, {hi}] (got {v})")
        params[name] = v
    for name, (default, _, _) in spec.items():
        if name not in params:
            params[name] = default_db if default is None else default
    if scheme == "modbus+rtu":
        params.setdefault("parity", "N")
        host = (parts.netloc + parts.path) if parts.netloc else parts.path
        if parts.netloc and not re.fullmatch(r"(?i)COM\d+", parts.netloc):
            host = "/" + host
        if not host or host == "/":
            raise UrlError(f"{text!r}: no serial device (e.g. modbus+rtu:///dev/ttyUSB0?baud=115200)")
        order = list(spec) + ["parity"]
        return PlcUrl(scheme, host, None, tuple(sorted(params.items(), key=lambda kv: order.index(kv[0]))))
    if parts.path not in ("", "/"):
        raise UrlError(f"{text!r}: unexpected path {parts.path!r}")
    try:
        hostname, port = parts.hostname, parts.port
    except ValueError as e:
        raise UrlError(f"{text!r}: bad port ({e})") from None
    if not hostname:
        raise UrlError(f"{text!r}: no host (e.g. {scheme}://192.168.0.10)")
    order = list(spec)
    return PlcUrl(scheme, hostname, default_port if port is None else port,
                  tuple(sorted(params.items(), key=lambda kv: order.index(kv[0]))))
