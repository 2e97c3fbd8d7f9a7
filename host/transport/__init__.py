"""PLC transports behind one interface: the data block as a byte image, read and written by offset.

`open_transport(url, cfg)` gives an S7 (python-snap7) or Modbus TCP/RTU (pymodbus) transport for
`s7://HOST[:PORT]?rack=0&slot=1&db=N`, `modbus+tcp://HOST[:PORT]?unit=1&base=0` or
`modbus+rtu://DEVICE?baud=115200&unit=1&base=0&parity=N&stopbits=1`.
"""
from __future__ import annotations

from host.transport.base import Transport, TransportError
from plc_logic.plc_url import PlcUrl, UrlError, parse_url

__all__ = ["Transport", "TransportError", "PlcUrl", "UrlError", "parse_url", "open_transport"]


def open_transport(url: PlcUrl | str, default_db: int = 1, timeout_s: float = 1.0) -> Transport:
    """An unconnected transport for `url` (call `connect()`, or use it as a context manager)."""
    if isinstance(url, str):
        url = parse_url(url, default_db)
    if url.scheme == "s7":
        from host.transport.s7 import S7Transport

        return S7Transport(url, timeout_s)
    from host.transport.modbus import ModbusTransport

    return ModbusTransport(url, timeout_s)
