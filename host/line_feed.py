"""Input lines for long-running commands: stdin or TCP connections read by threads into one
queue, so the consumer can keep a heartbeat and poll while the input is quiet."""
from __future__ import annotations

import queue
import socket
import sys
import threading
from typing import IO, Callable, Iterator

from host.plan_stream import read_batches

_END = object()


def open_input(path: str, command: str) -> IO[bytes]:
    """`path` opened for reading bytes ("-": stdin); a UsageError naming `command` when it cannot be."""
    from host.cli import UsageError

    if path == "-":
        return sys.stdin.buffer
    try:
        return open(path, "rb")
    except OSError as e:
        raise UsageError(f"{command}: cannot open {path}: {e.strerror}") from None


class LineFeed:
    """`add_stream(f)` / `listen(host, port)` feed batches of lines; `batches()` yields them."""

    def __init__(self) -> None:
        self.q: queue.Queue = queue.Queue()
        self.streams = 0  # open streams (and the listener); changed under _lock
        self._lock = threading.Lock()
        self.stop = threading.Event()
        self._server: socket.socket | None = None

    def add_stream(self, stream: IO[bytes], on_end: Callable[[], None] | None = None) -> None:
        with self._lock:
            self.streams += 1

        def pump() -> None:
            try:
                for batch in read_batches(stream):
                    self.q.put(batch)
            except OSError:
                pass
            finally:
                if on_end is not None:
                    on_end()
                self.q.put(_END)

        threading.Thread(target=pump, name="line-feed", daemon=True).start()

    def listen(self, host: str, port: int) -> tuple[str, int]:
        """Accept TCP connections; each one is a stream of lines. The bound address."""
        self._server = socket.create_server((host, port))
        with self._lock:
            self.streams += 1  # the listener itself: the feed never ends on its own

        def accept() -> None:
            while not self.stop.is_set():
                try:
                    conn, _ = self._server.accept()
                except OSError:
                    return
                self.add_stream(conn.makefile("rb"), on_end=conn.close)

        threading.Thread(target=accept, name="line-feed-accept", daemon=True).start()
        return self._server.getsockname()[:2]

    def batches(self, tick: Callable[[], None], period_s: float) -> Iterator[list[bytes]]:
        """Batches as they come; `tick()` at least every `period_s`; ends when every stream has
        ended (never while listening) or on `stop`."""
        while self.streams and not self.stop.is_set():
            try:
                item = self.q.get(timeout=period_s)
            except queue.Empty:
                tick()
                continue
            if item is _END:
                with self._lock:
                    self.streams -= 1
                continue
            yield item

    def close(self) -> None:
        self.stop.set()
        if self._server is not None:
            self._server.close()
