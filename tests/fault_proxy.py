"""A TCP fault proxy for the PLC protocols on 127.0.0.1: it relays whole requests (ISO-on-TCP
frames for S7, MBAP frames for Modbus TCP) one at a time, and on command cuts, delays, stalls
and replays them. The test thread arms a fault; the relay threads apply it.

    proxy = FaultProxy(("127.0.0.1", plc_port), "s7")
    proxy.cut_after(3)          # forward the 3rd request from now, drop the connection unanswered
    proxy.delay_s = 0.05        # every request waits 50 ms before it is forwarded
    proxy.stall(2.0)            # the next request is held 2 s (the client times out meanwhile)
    proxy.capture(is_publish)   # keep a copy of matching requests ...
    proxy.replay(proxy.captured[0])  # ... and deliver one again, later, its answer swallowed
    proxy.close()
"""
from __future__ import annotations

import socket
import threading
import time
from typing import Callable

from plc_logic.gate import mbap_frame, tpkt_frame

FRAMES = {"s7": tpkt_frame, "modbus": mbap_frame}


class FaultProxy:
    def __init__(self, upstream: tuple[str, int], protocol: str) -> None:
        self.upstream, self.frame = upstream, FRAMES[protocol]
        self.protocol = protocol
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.delay_s = 0.0
        self.requests = 0  # requests forwarded, all connections
        self.cuts = self.stalls = self.replays = 0
        self.captured: list[bytes] = []
        self._cut_at: int | None = None
        self._stall_s = 0.0
        self._match: Callable[[bytes], bool] | None = None
        self._replay: list[bytes] = []
        self._before: tuple[Callable[[bytes], bool], bytes] | None = None
        self._lock = threading.Lock()
        self._open: list[socket.socket] = []
        self._closed = False
        threading.Thread(target=self._accept, daemon=True).start()

    # --- the test's side ----------------------------------------------------------------------
    def cut_after(self, n: int) -> None:
        """Forward the n-th request from now, let the server answer, drop the connection."""
        with self._lock:
            self._cut_at = self.requests + n

    def stall(self, seconds: float) -> None:
        """Hold the next request `seconds` before forwarding it (on its old connection)."""
        with self._lock:
            self._stall_s = seconds

    def capture(self, match: Callable[[bytes], bool]) -> None:
        self._match = match

    def replay(self, request: bytes) -> None:
        """Deliver `request` again before the next request of the live connection."""
        with self._lock:
            self._replay.append(request)

    def replay_before(self, match: Callable[[bytes], bool], request: bytes) -> None:
        """Deliver `request` again just before the next request that `match`es."""
        with self._lock:
            self._before = (match, request)

    def cut_now(self) -> None:
        with self._lock:
            for s in self._open:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def close(self) -> None:
        self._closed = True
        self.listener.close()
        self.cut_now()

    # --- the relay ------------------------------------------------------------------------------
    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            threading.Thread(target=self._pump, args=(client,), daemon=True).start()

    def _pump(self, client: socket.socket) -> None:
        try:
            server = socket.create_connection(self.upstream, timeout=10.0)
        except OSError:
            client.close()
            return
        with self._lock:
            self._open += [client, server]
        try:
            while True:
                request = self.frame(client)
                with self._lock:
                    replays, self._replay = self._replay, []
                    stall, self._stall_s = self._stall_s, 0.0
                    if self._before is not None and self._before[0](request):
                        replays.append(self._before[1])
                        self._before = None
                for old in replays:
                    server.sendall(old)
                    self.frame(server)  # its answer: the client never asked
                    self.replays += 1
                if stall:
                    self.stalls += 1
                    time.sleep(stall)
                if self.delay_s:
                    time.sleep(self.delay_s)
                if self._match is not None and self._match(request):
                    self.captured.append(request)
                server.sendall(request)
                reply = self.frame(server)
                with self._lock:
                    self.requests += 1
                    cut = self._cut_at is not None and self.requests >= self._cut_at
                    if cut:
                        self._cut_at = None
                if cut:
                    self.cuts += 1
                    break
                client.sendall(reply)
        except (OSError, ConnectionError):
            pass
        finally:
            with self._lock:
                for s in (client, server):
                    if s in self._open:
                        self._open.remove(s)
            client.close()
            server.close()


def s7_write_at(offset: int) -> Callable[[bytes], bool]:
    """Matches an S7 write var job of one item at byte `offset` of the data block."""

    def match(frame: bytes) -> bool:
        pdu = frame[7:]
        if len(pdu) < 24 or pdu[1] != 1 or pdu[10] != 0x05:
            return False
        return int.from_bytes(pdu[21:24], "big") >> 3 == offset

    return match


def modbus_write_at(register: int) -> Callable[[bytes], bool]:
    """Matches a Modbus write multiple registers (FC 16) starting at `register`."""

    def match(frame: bytes) -> bool:
        return len(frame) > 9 and frame[7] == 16 and int.from_bytes(frame[8:10], "big") == register

    return match
