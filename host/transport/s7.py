"""S7 transport (python-snap7 client): the data block `db` of the s7:// URL, chunked to the
negotiated PDU (a write carries pdu - 35 bytes, a read pdu - 18: 445 / 462 at a 480-byte PDU)."""
from __future__ import annotations

import snap7
from snap7.error import S7Error

from host.transport.base import Transport, TransportError
from plc_logic.plc_url import PlcUrl


class S7Transport(Transport):
    def __init__(self, url: PlcUrl, timeout_s: float):
        super().__init__(url, timeout_s)
        self.db = int(url.get("db"))
        self.client: snap7.Client | None = None

    def connect(self) -> None:
        self.close()
        client = snap7.Client()
        try:
            client.connect(self.url.host, int(self.url.get("rack")), int(self.url.get("slot")), self.url.port or 102)
        except (S7Error, OSError) as e:
            raise self.error("cannot connect", e) from None
        conn = client.connection
        if conn is not None and conn.socket is not None:
            conn.timeout = self.timeout_s
            conn.socket.settimeout(self.timeout_s)
        self.max_write = client.pdu_length - 35
        self.max_read = client.pdu_length - 18
        if self.max_write < 32:
            client.disconnect()
            raise TransportError(f"{self.url}: negotiated PDU of {client.pdu_length} bytes is too small")
        self.client = client

    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.disconnect()
            except (S7Error, OSError):
                pass
            self.client = None

    def _live(self) -> snap7.Client:
        if self.client is None:
            raise TransportError(f"{self.url}: not connected")
        return self.client

    def _read(self, offset: int, size: int) -> bytes:
        try:
            return bytes(self._live().db_read(self.db, offset, size))
        except (S7Error, OSError) as e:
            self.close()
            raise self.error(f"read DB{self.db}.DBB{offset} ({size} bytes) failed", e) from None

    def _write(self, offset: int, data: bytes) -> None:
        try:
            self._live().db_write(self.db, offset, bytearray(data))
        except (S7Error, OSError) as e:
            self.close()
            raise self.error(f"write DB{self.db}.DBB{offset} ({len(data)} bytes) failed", e) from None
