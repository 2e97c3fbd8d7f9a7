"""The soft PLC of `flexsort plc emulate`: a protocol server holding the data block, the reference
function block scanning it in real time, and an encoder advancing at the belt speed.

    plc = SoftPlc(layout, cfg, parse_url("s7://127.0.0.1:0?db=100"))
    url = plc.start()          # the server listens (port 0: a free port; `url` says which)
    plc.run(duration_s=5.0)    # scans in this thread (or plc.start_scanning() for a thread)
    plc.stop()

Servers: S7 (python-snap7's Server, the DB registered by its number), Modbus TCP and RTU
(pymodbus's server, the image on holding registers from `base`). A request that would write a
PLC-owned byte is refused (S7 error / Modbus illegal address) and reported through `note`: a
host must never write one. The scan holds the image lock, so a scan never sees half a request.
"""
from __future__ import annotations

import asyncio
import socket
import struct
import threading
import time
from typing import Callable

from foundation.config import Config
from plc_logic.plc_url import PlcUrl
from plc_logic.codec import Codec, FireRecord
from plc_logic.function_block import FunctionBlock, ValveEvent
from plc_logic.layout import PLC, Layout

MAX_LAG_S = 0.1  # scans later than this behind real time are dropped


class SoftPlc:
    def __init__(self, layout: Layout, cfg: Config, url: PlcUrl, *, encoder_start: int = 0,
                 encoder: Callable[[float], int] | None = None,
                 on_record: Callable[[float, FireRecord], None] | None = None,
                 on_valves: Callable[[float, ValveEvent], None] | None = None,
                 note: Callable[[str], None] = lambda msg: None):
        self.layout, self.cfg, self.url = layout, cfg, url
        self.codec = Codec(layout)
        self.image = self.codec.new_image()
        self.fb = FunctionBlock(layout, cfg)
        self.scan_s = cfg.plc.scan_s
        rate = cfg.belt.speed_mps * cfg.encoder.pulses_per_m
        self.encoder = encoder or (lambda t: encoder_start + round(t * rate))
        self.on_record, self.on_valves, self.note = on_record, on_valves, note
        self.lock = threading.Lock()
        self._plc_ranges = layout.owned_ranges(PLC)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._server = None
        self.scans = self.overruns = self.refused = 0
        self.t0 = time.monotonic()

    # --- the image guard --------------------------------------------------------------------
    def plc_owned(self, offset: int, size: int) -> bool:
        """Whether bytes [offset, offset + size) touch a PLC-owned byte."""
        return any(a < offset + size and offset < b for a, b in self._plc_ranges)

    def _refuse(self, what: str) -> None:
        self.refused += 1
        self.note(f"refused {what}: it covers PLC-owned bytes (see `flexsort plc layout --json`)")

    # --- servers ------------------------------------------------------------------------------
    def start(self) -> PlcUrl:
        """Start the protocol server; the URL it listens on (the real port when 0 was asked)."""
        if self.url.port:  # both servers set SO_REUSEPORT: a second one would share the port silently
            try:
                with socket.socket() as probe:
                    probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is no owner
                    probe.bind((socket.gethostbyname(self.url.host), self.url.port))
            except OSError as e:
                raise OSError(f"port {self.url.port}: {e.strerror or e}") from None
        if self.url.scheme == "s7":
            url = self._start_s7()
        else:
            url = self._start_modbus()
        self.url = url
        return url

    def _start_s7(self) -> PlcUrl:
        from snap7.server import Server
        from snap7.type import SrvArea

        plc = self

        class GuardedServer(Server):
            def _write_to_memory_area(self, area, db_number, start, write_data):  # noqa: ANN001
                if plc.plc_owned(start, len(write_data)):
                    plc._refuse(f"an S7 write of DB{db_number}.DBB{start} ({len(write_data)} bytes)")
                    return False
                return super()._write_to_memory_area(area, db_number, start, write_data)

        server = GuardedServer(log=False)
        db = int(self.url.get("db"))
        server.register_area(SrvArea.DB, db, self.image)
        self.lock = server.area_locks[next(k for k in server.area_locks if k[1] == db)]
        try:
            address = socket.gethostbyname(self.url.host)
        except OSError as e:
            raise OSError(f"cannot resolve {self.url.host!r}: {e}") from None
        server.start_to(address, self.url.port)
        self._server = server
        port = server.server_socket.getsockname()[1]
        return PlcUrl(self.url.scheme, self.url.host, port, self.url.params)

    def _start_modbus(self) -> PlcUrl:
        from pymodbus.constants import ExcCodes
        from pymodbus.simulator import DataType, SimData, SimDevice

        base = int(self.url.get("base"))
        nregs = (self.layout.size + 1) // 2
        if base + nregs > 65536:
            raise OSError(f"base {base} + {nregs} registers is beyond register 65535")
        image = self.image

        async def action(fc, start, address, count, registers, values):  # noqa: ANN001
            off = (address - base) * 2
            if values is None:
                with self.lock:
                    regs = struct.unpack_from(f">{count}H", image, off)
                registers[address - start:address - start + count] = regs
                return None
            if self.plc_owned(off, 2 * len(values)):
                self._refuse(f"a Modbus write of {len(values)} registers at {address}")
                return ExcCodes.ILLEGAL_ADDRESS
            with self.lock:
                struct.pack_into(f">{len(values)}H", image, off, *values)
            return None

        device = SimDevice(id=int(self.url.get("unit")), action=action,
                           simdata=[SimData(address=base, count=nregs, values=0, datatype=DataType.REGISTERS)])
        self._server = ModbusServerThread(device, self.url)
        return self._server.start()

    # --- scanning -----------------------------------------------------------------------------
    def scan_once(self, t: float) -> None:
        """One scan at `t` seconds after the start."""
        now_us = int((self.t0 + t) * 1e6)
        before = self.fb.fire_index
        with self.lock:
            events = self.fb.scan(self.image, now_us, self.encoder(t))
            records = []
            if self.on_record is not None and self.fb.fire_index != before:
                n = (self.fb.fire_index - before) & 0xFFFFFFFF
                records = [self.codec.fire_record(self.image, before + k) for k in range(n)]
        self.scans += 1
        for rec in records:
            self.on_record(t, rec)
        if self.on_valves is not None:
            for ev in events:
                self.on_valves(t, ev)

    def run(self, duration_s: float | None = None) -> None:
        """Scan every plc.scan_s in real time until `stop()` (or `duration_s`). Scan k runs at
        (or, when the process was held up, soon after) t = k·scan_s with the clock and encoder
        of t, so the function block sees an exact scan grid; only when it falls more than
        `MAX_LAG_S` behind are scans dropped (counted in `overruns`)."""
        self.t0 = time.monotonic() if self.scans == 0 else self.t0
        k = 0
        start = time.monotonic() - self.t0
        while not self._stop.is_set():
            t = start + k * self.scan_s
            if duration_s is not None and t - start > duration_s:
                break
            delay = self.t0 + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -MAX_LAG_S:  # far behind: drop the missed scans
                self.overruns += 1
                k += int(-delay / self.scan_s)
                t = start + k * self.scan_s
            self.scan_once(t)
            k += 1

    def start_scanning(self) -> threading.Thread:
        t = threading.Thread(target=self.run, name="soft-plc-scan", daemon=True)
        t.start()
        self._threads.append(t)
        return t

    def request_stop(self) -> None:
        """Ask `run` to return after the current scan (safe from a signal handler)."""
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=5.0)
        if self._server is not None:
            self._server.stop()
        self._server = None

    def __enter__(self) -> "SoftPlc":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class ModbusServerThread:
    """pymodbus's server (TCP or RTU, by the URL) for one SimDevice, in a thread with its own
    event loop. `start()` returns the URL it listens on (the real port when 0 was asked)."""

    def __init__(self, device, url: PlcUrl):  # noqa: ANN001
        self.device, self.url = device, url
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> PlcUrl:
        ready = threading.Event()
        failure: list[BaseException] = []
        bound: list[int] = []

        def serve() -> None:
            loop = asyncio.new_event_loop()
            try:
                loop.run_until_complete(self._serve(ready, bound))
            except BaseException as e:  # reported by start()
                failure.append(e)
                ready.set()
            finally:
                loop.close()

        self._thread = threading.Thread(target=serve, name="modbus-server", daemon=True)
        self._thread.start()
        if not ready.wait(10.0):
            raise OSError("the Modbus server did not start")
        if failure:
            raise OSError(str(failure[0]))
        return PlcUrl(self.url.scheme, self.url.host, bound[0] if bound else self.url.port, self.url.params)

    async def _serve(self, ready: threading.Event, bound: list[int]) -> None:
        from pymodbus.server import ModbusSerialServer, ModbusTcpServer

        u = self.url
        if u.scheme == "modbus+tcp":
            server = ModbusTcpServer(self.device, address=(u.host, u.port))
        else:
            server = ModbusSerialServer(self.device, port=u.host, baudrate=int(u.get("baud")),
                                        parity=str(u.get("parity")), stopbits=int(u.get("stopbits")),
                                        bytesize=int(u.get("bytesize")))
        await server.serve_forever(background=True)
        sockets = getattr(getattr(server, "transport", None), "sockets", None)
        if sockets:
            bound.append(sockets[0].getsockname()[1])
        ready.set()
        while not self._stop.is_set():
            await asyncio.sleep(0.02)
        await server.shutdown()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
