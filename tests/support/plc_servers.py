"""Real protocol servers on 127.0.0.1 holding a passive data block (nothing scans it), for the
transport and download tests: python-snap7's Server, pymodbus's server (TCP, or RTU on a pty
link), and a TCP relay that can drop a connection after a given request."""
from __future__ import annotations

import socket
import struct
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field

from plc_logic.codec import Codec
from plc_logic.gate import tpkt_frame
from plc_logic.layout import PLC, Layout

PATTERN = 0xA5  # PLC-owned bytes (other than identity) hold this, so a host write shows


def plc_image(layout: Layout) -> bytearray:
    """What a PLC's data block holds: identity values, PLC-owned bytes patterned, host bytes zero."""
    image = bytearray(layout.size)
    for a, b in layout.owned_ranges(PLC):
        image[a:b] = bytes([PATTERN]) * (b - a)
    codec = Codec(layout)
    codec.write_identity(image)
    codec.set(image, "read_index", 0)  # a PLC starts with an empty ring
    return image


@dataclass
class Db:
    url: str
    image: bytearray  # live (S7) or read back on demand (Modbus: `read()`)
    writes: list[tuple[int, int]] = field(default_factory=list)  # (byte offset, size) per request
    snapshots: list[bytes] = field(default_factory=list)  # the image after each write (S7)
    read: object = None


@contextmanager
def s7_db(layout: Layout, db: int = 100, image: bytearray | None = None, port: int = 0):
    from snap7.server import Server
    from snap7.type import SrvArea

    image = plc_image(layout) if image is None else image
    server = Server(log=False)
    server.register_area(SrvArea.DB, db, image)
    out = Db("", image)

    def on_event(ev) -> None:
        if ev.EvtCode == 0x00040000 and ev.EvtParam2 == db:  # EVC_DATA_WRITE
            out.writes.append((ev.EvtParam3, ev.EvtParam4))
            out.snapshots.append(bytes(image))

    server.set_events_callback(on_event)
    server.start_to("127.0.0.1", port)
    out.port = server.server_socket.getsockname()[1]
    out.url = f"s7://127.0.0.1:{out.port}?rack=0&slot=1&db={db}"
    out.server = server
    try:
        yield out
    finally:
        server.stop()


@contextmanager
def modbus_db(layout: Layout, url: str, image: bytearray | None = None):
    """pymodbus's server with the image on holding registers from the URL's `base`."""
    from pymodbus.simulator import DataType, SimData, SimDevice

    from host.transport import open_transport, parse_url
    from plc_logic.soft_plc import ModbusServerThread

    u = parse_url(url)
    image = plc_image(layout) if image is None else image
    regs = list(struct.unpack(f">{len(image) // 2}H", image))
    out = Db("", image)
    base = int(u.get("base"))

    async def record(fc, start, address, count, registers, values):  # noqa: ANN001
        if values is not None:
            out.writes.append(((address - base) * 2, 2 * len(values)))
        return None

    device = SimDevice(id=int(u.get("unit")), action=record,
                       simdata=[SimData(address=base, values=regs, datatype=DataType.REGISTERS)])
    server = ModbusServerThread(device, u)
    out.url = str(server.start())

    def read() -> bytes:  # through a second client: what an independent master reads
        with open_transport(out.url) as t:
            return t.read(0, layout.size)

    out.read = read
    try:
        yield out
    finally:
        server.stop()


class CuttingRelay:
    """A TCP relay to `upstream`; once armed with n, it forwards the n-th ISO-on-TCP (TPKT) request
    of the next connection, lets the server answer, and drops the connection without passing the
    answer on: the request took effect, the client never hears so."""

    def __init__(self, upstream: tuple[str, int]):
        self.upstream = upstream
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.cut_at: int | None = None
        self.cuts = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            server = socket.create_connection(self.upstream)
            cut_at, self.cut_at = self.cut_at, None
            threading.Thread(target=self._pump, args=(client, server, cut_at), daemon=True).start()

    def _pump(self, client: socket.socket, server: socket.socket, cut_at: int | None) -> None:
        n = 0
        try:
            while True:
                request = tpkt_frame(client)
                n += 1
                server.sendall(request)
                reply = tpkt_frame(server)
                if n == cut_at:
                    self.cuts += 1
                    break
                client.sendall(reply)
        except OSError:
            pass
        finally:
            client.close()
            server.close()

    def close(self) -> None:
        self.listener.close()


class RawS7:
    """A bare ISO-on-TCP S7 client for the requests python-snap7's client does not send as one
    PDU (a write var job with several items): connect, set up, then `job(pdu)` → the reply PDU."""

    def __init__(self, port: int, host: str = "127.0.0.1"):
        self.sock = socket.create_connection((host, port), timeout=5.0)
        self.sequence = 0
        cr = bytes([0x11, 0xE0, 0, 0, 0, 1, 0, 0xC0, 1, 0x0A, 0xC1, 2, 1, 0, 0xC2, 2, 1, 1])
        self.sock.sendall(struct.pack(">BBH", 3, 0, 4 + len(cr)) + cr)
        tpkt_frame(self.sock)  # the connection confirm
        self.job(bytes([0xF0, 0, 0, 1, 0, 1, 0x01, 0xE0]), b"")  # setup communication, PDU 480

    def job(self, params: bytes, data: bytes) -> bytes:
        self.sequence += 1
        pdu = struct.pack(">BBHHHH", 0x32, 1, 0, self.sequence, len(params), len(data)) + params + data
        self.sock.sendall(struct.pack(">BBH", 3, 0, 7 + len(pdu)) + b"\x02\xf0\x80" + pdu)
        return tpkt_frame(self.sock)[7:]

    def write(self, db: int, items: list[tuple[int, bytes]]) -> list[int]:
        """One write var job of byte items (offset, data); the item return codes of the ack."""
        params = bytes([0x05, len(items)])
        data = b""
        for k, (offset, value) in enumerate(items):
            params += bytes([0x12, 0x0A, 0x10, 0x02]) + struct.pack(">HHB", len(value), db, 0x84) \
                + (offset * 8).to_bytes(3, "big")
            data += bytes([0, 0x04]) + struct.pack(">H", 8 * len(value)) + value
            if len(value) % 2 and k < len(items) - 1:
                data += b"\0"
        reply = self.job(params, data)
        if reply[10:12] != b"\0\0":
            raise OSError(f"S7 error {reply[10:12].hex()}")
        return list(reply[14:14 + len(items)])

    def close(self) -> None:
        self.sock.close()
