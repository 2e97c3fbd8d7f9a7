"""The transport interface: connect, read and write bytes of the image, each request ≤ the PDU."""
from __future__ import annotations

import logging
from abc import ABC, abstractmethod

from plc_logic.plc_url import PlcUrl

for _name in ("snap7", "pymodbus"):  # their warnings are ours to report, as one line
    logging.getLogger(_name).addHandler(logging.NullHandler())
    logging.getLogger(_name).propagate = False


class TransportError(Exception):
    """The PLC cannot be reached or refused a request; the message names the URL."""


class Transport(ABC):
    """The data block of one PLC. `write` sends `data` in requests of at most `max_write` bytes
    (split on `max_write` boundaries, in order); `read` likewise with `max_read`."""

    max_write: int = 0
    max_read: int = 0

    def __init__(self, url: PlcUrl, timeout_s: float):
        self.url = url
        self.timeout_s = timeout_s

    @abstractmethod
    def connect(self) -> None:
        """Open the connection (TransportError when it fails)."""

    @abstractmethod
    def close(self) -> None:
        """Close the connection; safe to call twice."""

    @abstractmethod
    def _read(self, offset: int, size: int) -> bytes:
        """One request: `size` ≤ max_read bytes at `offset`."""

    @abstractmethod
    def _write(self, offset: int, data: bytes) -> None:
        """One request: `data` (≤ max_write bytes) at `offset`."""

    def read(self, offset: int, size: int) -> bytes:
        if size <= self.max_read:
            return self._read(offset, size)
        parts = []
        for start in range(offset, offset + size, self.max_read):
            parts.append(self._read(start, min(self.max_read, offset + size - start)))
        return b"".join(parts)

    def write(self, offset: int, data: bytes) -> None:
        for start in range(0, len(data), self.max_write):
            self._write(offset + start, data[start:start + self.max_write])

    def error(self, what: str, e: BaseException | str) -> TransportError:
        return TransportError(f"{self.url}: {what}: {e}")

    def __enter__(self) -> "Transport":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
