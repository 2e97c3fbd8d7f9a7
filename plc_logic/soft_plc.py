"""The soft PLC of `flexsort plc emulate`: a protocol server holding the data block, the reference
function block scanning it in real time, and an encoder advancing at the belt speed.

    plc = SoftPlc(layout, cfg, parse_url("s7://127.0.0.1:0?db=100"))
    url = plc.start()          # the server listens (port 0: a free port; `url` says which)
    plc.run(duration_s=5.0)    # scans in this thread (or plc.start_scanning() for a thread)
    plc.stop()

Servers: S7 (python-snap7's Server, the DB registered by its number), Modbus TCP and RTU
(pymodbus's server, the image on holding registers from `base`). Over TCP the clients reach the
server through `plc_logic.gate.Gate` (idle clients closed after plc.client_idle_s, at most
MAX_CLIENTS at once, both noted). Every way to write the image passes the ownership guard or is
refused, and each refusal is reported through `note` (README "Soft PLC hardening"): an S7 write
var job is answered here item by item (an item touching a PLC-owned byte gets "access denied",
the others are written, all under the image lock); S7 block download is refused; Modbus
register writes (FC 6, 16, 22, 23) pass the guard in the server's callback (illegal address),
coil writes (FC 5, 15) are refused (the image has no coils). The scan holds the image lock, so
a scan never sees half a request.
"""
from __future__ import annotations

import asyncio
import socket
import struct
import threading
import time
from typing import Any, Callable

from foundation.config import Config
from plc_logic import s7_pdu
from plc_logic.codec import Codec, FireRecord
from plc_logic.gate import Gate, mbap_frame, tpkt_frame
from plc_logic.plc_url import PlcUrl
from plc_logic.function_block import FunctionBlock, ValveEvent
from plc_logic.layout import PLC, Layout

MAX_LAG_S = 0.1  # scans later than this behind real time are dropped
MAX_CLIENTS = 64  # connections at once (python-snap7's default); more are refused with a note
COILS = (5, 15)  # Modbus coil writes: the image has no coils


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
        self._server: Any = None  # python-snap7's Server or a ModbusServerThread: both stop()
        self._gate: Gate | None = None
        self.scans = self.overruns = self.refused = 0
        self.t0 = time.monotonic()

    # --- the image guard --------------------------------------------------------------------
    def plc_owned(self, offset: int, size: int) -> bool:
        """Whether bytes [offset, offset + size) touch a PLC-owned byte."""
        return any(a < offset + size and offset < b for a, b in self._plc_ranges)

    def _refuse(self, what: str, why: str = "it covers PLC-owned bytes (see `flexsort plc layout --json`)") -> None:
        self.refused += 1
        self.note(f"refused {what}: {why}")

    # --- servers ------------------------------------------------------------------------------
    def start(self) -> PlcUrl:
        """Start the protocol server (behind the gate over TCP); the URL it listens on (the real
        port when 0 was asked)."""
        u = self.url
        if u.scheme == "modbus+rtu":
            self.url = self._start_modbus(u)
            return self.url
        try:
            address = socket.gethostbyname(u.host)
        except OSError as e:
            raise OSError(f"cannot resolve {u.host!r}: {e}") from None
        try:
            gate_socket = socket.create_server((address, u.port or 0))
        except OSError as e:
            raise OSError(f"port {u.port}: {e.strerror or e}") from None
        inner = PlcUrl(u.scheme, "127.0.0.1", 0, u.params)
        answer: Callable[[bytes], bytes | None] = self._s7_answer if u.scheme == "s7" else _server_answers
        inner_url = self._start_s7(inner) if u.scheme == "s7" else self._start_modbus(inner)
        assert inner_url.port is not None
        frame = tpkt_frame if u.scheme == "s7" else mbap_frame
        self._gate = Gate(gate_socket, ("127.0.0.1", inner_url.port), frame, answer,
                          idle_s=self.cfg.plc.client_idle_s, max_clients=MAX_CLIENTS, note=self.note)
        self.url = PlcUrl(u.scheme, u.host, self._gate.port, u.params)
        return self.url

    def _start_s7(self, url: PlcUrl) -> PlcUrl:
        from snap7.server import Server
        from snap7.type import SrvArea

        server = Server(log=False, max_clients=MAX_CLIENTS + 1)
        self.db = int(url.get("db"))
        server.register_area(SrvArea.DB, self.db, self.image)
        self.lock = server.area_locks[next(k for k in server.area_locks if k[1] == self.db)]
        server.start_to(url.host, 0)
        self._server = server
        assert server.server_socket is not None
        return PlcUrl(url.scheme, url.host, server.server_socket.getsockname()[1], url.params)

    def _s7_answer(self, frame: bytes) -> bytes | None:
        """The soft PLC's own answer to an S7 request that could write the block (None: the
        server answers)."""
        job = s7_pdu.parse(frame)
        if job is None:
            return None
        if job.pdu_type == s7_pdu.ACK_DATA or job.function in s7_pdu.DOWNLOAD:
            what = s7_pdu.DOWNLOAD.get(job.function, "a download reply")  # type: ignore[arg-type]
            self._refuse(f"an S7 block download ({what})", "block download writes the whole data block")
            return s7_pdu.error_ack(job.sequence, job.function)
        if job.function != s7_pdu.WRITE_VAR:
            return None
        if job.malformed:
            self._refuse("an S7 write", job.malformed)
            return s7_pdu.error_ack(job.sequence, job.function, 0x8500)
        codes, refused = [], []
        image = self.image
        with self.lock:
            for k, it in enumerate(job.items):
                size = 1 if it.bit is not None else len(it.data)
                if it.area != s7_pdu.AREA_DB or it.db != self.db:
                    codes.append(s7_pdu.NO_OBJECT)
                elif it.offset + size > len(image):
                    codes.append(s7_pdu.BAD_ADDRESS)
                elif self.plc_owned(it.offset, size):
                    codes.append(s7_pdu.ACCESS_DENIED)
                    where = f"an S7 write of DB{it.db}.DBB{it.offset} ({size} bytes)"
                    refused.append(where if len(job.items) == 1 else f"item {k + 1} of {len(job.items)} of {where}")
                else:
                    if it.bit is None:
                        image[it.offset:it.offset + size] = it.data
                    else:
                        mask = 1 << it.bit
                        image[it.offset] = (image[it.offset] | mask) if it.data[0] & 1 else (image[it.offset] & ~mask)
                    codes.append(s7_pdu.OK)
        for what in refused:
            self._refuse(what)
        return s7_pdu.write_ack(job.sequence, codes)

    def _start_modbus(self, url: PlcUrl) -> PlcUrl:
        from pymodbus.constants import ExcCodes
        from pymodbus.simulator import DataType, SimData, SimDevice

        base = int(url.get("base"))
        nregs = (self.layout.size + 1) // 2
        if base + nregs > 65536:
            raise OSError(f"base {base} + {nregs} registers is beyond register 65535")
        image = self.image

        async def action(fc: int, start: int, address: int, count: int, registers: list[int],
                         values: list[int] | list[bool] | None) -> ExcCodes | None:
            off = (address - base) * 2
            if values is None:
                with self.lock:
                    regs = struct.unpack_from(f">{count}H", image, off)
                registers[address - start:address - start + count] = regs
                return None
            if fc in COILS:
                self._refuse(f"a Modbus coil write (function {fc}) at {address}", "the data block has no coils")
                return ExcCodes.ILLEGAL_FUNCTION
            if self.plc_owned(off, 2 * len(values)):
                self._refuse(f"a Modbus write (function {fc}) of {len(values)} registers at {address}")
                return ExcCodes.ILLEGAL_ADDRESS
            with self.lock:
                struct.pack_into(f">{len(values)}H", image, off, *values)
            return None

        device = SimDevice(id=int(url.get("unit")), action=action,
                           simdata=[SimData(address=base, count=nregs, values=0, datatype=DataType.REGISTERS)])
        self._server = ModbusServerThread(device, url)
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
        if self.on_record is not None:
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
        if self._gate is not None:
            self._gate.stop()
        self._gate = None
        if self._server is not None:
            self._server.stop()
        self._server = None

    def __enter__(self) -> "SoftPlc":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _server_answers(request: bytes) -> None:
    """The gate's answer for Modbus TCP: none of its own, the server answers every request."""
    return None


class ModbusServerThread:
    """pymodbus's server (TCP or RTU, by the URL) for one SimDevice, in a thread with its own
    event loop. `start()` returns the URL it listens on (the real port when 0 was asked)."""

    def __init__(self, device: Any, url: PlcUrl) -> None:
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
        server: Any
        if u.scheme == "modbus+tcp":
            server = ModbusTcpServer(self.device, address=(u.host, u.port or 0))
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
