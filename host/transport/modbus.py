"""Modbus transport (pymodbus; RTU through pyserial): the image on holding registers, register
base + k = image bytes 2k (high) and 2k + 1 (low). Writes ≤ 123 registers, reads ≤ 125."""
from __future__ import annotations

import struct

from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ModbusException

from host.transport.base import Transport, TransportError
from plc_logic.plc_url import PlcUrl

MAX_WRITE_REGISTERS = 123
MAX_READ_REGISTERS = 125


class ModbusTransport(Transport):
    max_write = 2 * MAX_WRITE_REGISTERS
    max_read = 2 * MAX_READ_REGISTERS

    def __init__(self, url: PlcUrl, timeout_s: float):
        super().__init__(url, timeout_s)
        self.unit = int(url.get("unit"))
        self.base = int(url.get("base"))
        self.client: ModbusTcpClient | ModbusSerialClient | None = None

    def connect(self) -> None:
        self.close()
        u = self.url
        if u.scheme == "modbus+tcp":
            client: ModbusTcpClient | ModbusSerialClient = ModbusTcpClient(u.host, port=u.port or 502, timeout=self.timeout_s, retries=0,
                                     reconnect_delay=0, reconnect_delay_max=0)
        else:
            client = ModbusSerialClient(u.host, baudrate=int(u.get("baud")), parity=str(u.get("parity")),
                                        stopbits=int(u.get("stopbits")), bytesize=int(u.get("bytesize")),
                                        timeout=self.timeout_s, retries=0, reconnect_delay=0,
                                        reconnect_delay_max=0)
        try:
            ok = client.connect()
        except (ModbusException, OSError) as e:
            raise self.error("cannot connect", e) from None
        if not ok:
            client.close()
            raise TransportError(f"{u}: cannot connect")
        self.client = client

    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except (ModbusException, OSError):
                pass
            self.client = None

    def _live(self) -> ModbusTcpClient | ModbusSerialClient:
        if self.client is None:
            raise TransportError(f"{self.url}: not connected")
        return self.client

    def _register(self, offset: int, size: int) -> int:
        if offset % 2 or size % 2:
            raise ValueError(f"Modbus access must be register aligned (offset {offset}, {size} bytes)")
        reg = self.base + offset // 2
        if reg + size // 2 > 65536:
            raise TransportError(f"{self.url}: register {reg + size // 2 - 1} is beyond 65535")
        return reg

    def _read(self, offset: int, size: int) -> bytes:
        reg, n = self._register(offset, size), size // 2
        try:
            rr = self._live().read_holding_registers(reg, count=n, device_id=self.unit)
        except (ModbusException, OSError) as e:
            self.close()
            raise self.error(f"read of {n} registers at {reg} failed", e) from None
        if rr.isError() or len(rr.registers) != n:
            raise TransportError(f"{self.url}: read of {n} registers at {reg} refused: {rr}")
        return struct.pack(f">{n}H", *rr.registers)

    def _write(self, offset: int, data: bytes) -> None:
        reg, n = self._register(offset, len(data)), len(data) // 2
        values = list(struct.unpack(f">{n}H", data))
        try:
            rr = self._live().write_registers(reg, values, device_id=self.unit)
        except (ModbusException, OSError) as e:
            self.close()
            raise self.error(f"write of {n} registers at {reg} failed", e) from None
        if rr.isError():
            raise TransportError(f"{self.url}: write of {n} registers at {reg} refused: {rr}")
