"""The soft PLC's front door: a TCP relay in front of its protocol server (python-snap7's or
pymodbus's, bound to a private loopback port) that owns every client connection. It closes a
client idle for `idle_s` and notes it, refuses clients beyond `max_clients` with a note, and
lets the soft PLC answer a request itself (`answer(frame)` returns the reply) before anything
reaches the server: that is where S7 writes pass the ownership guard (README "Soft PLC
hardening"). One request at a time per connection, in order, as both protocols are used."""
from __future__ import annotations

import socket
import threading
from typing import Callable

Frame = Callable[[socket.socket], bytes]
UPSTREAM_TIMEOUT_S = 5.0


def _exact(sock: socket.socket, n: int) -> bytes:
    out = b""
    while len(out) < n:
        chunk = sock.recv(n - len(out))
        if not chunk:
            raise ConnectionError("closed")
        out += chunk
    return out


def tpkt_frame(sock: socket.socket) -> bytes:
    """One ISO-on-TCP frame (RFC 1006: 3, 0, total length)."""
    head = _exact(sock, 4)
    if head[0] != 3:
        raise ConnectionError(f"not a TPKT frame (version {head[0]})")
    size = int.from_bytes(head[2:4], "big")
    if size < 7:
        raise ConnectionError(f"TPKT length {size}")
    return head + _exact(sock, size - 4)


def mbap_frame(sock: socket.socket) -> bytes:
    """One Modbus TCP frame (MBAP: transaction, protocol 0, length of unit id + PDU)."""
    head = _exact(sock, 7)
    size = int.from_bytes(head[4:6], "big")
    if head[2:4] != b"\0\0" or not 2 <= size <= 254:
        raise ConnectionError("not a Modbus TCP frame")
    return head + _exact(sock, size - 1)


class Gate:
    def __init__(self, listener: socket.socket, upstream: tuple[str, int], frame: Frame,
                 answer: Callable[[bytes], bytes | None], *, idle_s: float, max_clients: int,
                 note: Callable[[str], None]) -> None:
        self.upstream, self.frame, self.answer = upstream, frame, answer
        self.idle_s, self.max_clients, self.note = idle_s, max_clients, note
        self.listener = listener
        self.port = self.listener.getsockname()[1]
        self.clients = 0
        self.idle_closed = self.turned_away = 0
        self._lock = threading.Lock()
        self._open: set[socket.socket] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="plc-gate", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        self.listener.settimeout(0.1)
        while not self._stop.is_set():
            try:
                client, address = self.listener.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            with self._lock:
                full = self.clients >= self.max_clients
                if not full:
                    self.clients += 1
            if full:
                self.turned_away += 1
                self.note(f"client limit of {self.max_clients} connections reached: refused {address[0]}:{address[1]}")
                client.close()
                continue
            threading.Thread(target=self._serve, args=(client, address), daemon=True).start()

    def _serve(self, client: socket.socket, address: tuple[str, int]) -> None:
        server = None
        try:
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            server = socket.create_connection(self.upstream, timeout=UPSTREAM_TIMEOUT_S)
            server.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._open.update((client, server))
            client.settimeout(self.idle_s)
            while not self._stop.is_set():
                try:
                    request = self.frame(client)
                except socket.timeout:
                    self.idle_closed += 1
                    self.note(f"closed {address[0]}:{address[1]}: idle for {self.idle_s:g} s (plc.client_idle_s)")
                    return
                reply = self.answer(request)
                if reply is None:
                    server.sendall(request)
                    reply = self.frame(server)
                client.sendall(reply)
        except (OSError, ConnectionError):
            pass  # the client (or the stop) ended the connection
        finally:
            with self._lock:
                self.clients -= 1
                for s in (client, server):
                    if s is not None:
                        self._open.discard(s)
                        s.close()

    def stop(self) -> None:
        self._stop.set()
        self.listener.close()
        with self._lock:
            for s in list(self._open):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
        self._thread.join(timeout=2.0)
