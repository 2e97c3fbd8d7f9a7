"""Input of long-running commands: files, stdin or TCP connections read by threads into bounded
queues, so that the consumer keeps a heartbeat and polls while the input is quiet.

    feed = LineFeed(); feed.add_stream(sys.stdin.buffer)     # batches of lines, as they come
    for batch in feed.batches(tick, period_s): ...

    feed = Feed()                                             # several inputs merged by a key
    nir = feed.source("nir", read_lines, key=encoder_of)
    nir.add_stream(open_input("nir.jsonl", "fuse"))
    frames = feed.source("frames", read_frames, key=encoder_of)
    frames.listen("127.0.0.1", 0)
    for name, item in feed.events(tick, period_s, wait_s): ...
"""
from __future__ import annotations

import os
import queue
import signal
import socket
import stat
import sys
import threading
import time
from contextlib import contextmanager
from typing import IO, Any, Callable, Iterable, Iterator

from host.plan_stream import read_batches

_END = object()  # a stream has ended
_NONE = object()  # no item waiting


def open_input(path: str, command: str, what: str = "") -> IO[bytes]:
    """`path` opened for reading bytes ("-": stdin); a UsageError naming `command` (and `what`
    the input is) when it cannot be."""
    from foundation.errors import UsageError

    if path == "-":
        return sys.stdin.buffer
    try:
        return open(path, "rb")
    except OSError as e:
        raise UsageError(f"{command}: cannot open {what + ' ' if what else ''}{path}: {e.strerror}") from None


def listen_address(text: str, where: str, example: str = "127.0.0.1:5555") -> tuple[str, int]:
    """(host, port) of "HOST:PORT" (no host: 127.0.0.1); a UsageError starting with `where`."""
    from foundation.errors import UsageError

    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or int(port) > 65535:
        raise UsageError(f"{where}: expected HOST:PORT, e.g. {example}")
    return host or "127.0.0.1", int(port)


def is_live(stream: IO[bytes]) -> bool:
    """Whether `stream` is fed as it happens (pipe, socket, terminal), not a file on disk."""
    try:
        return not stat.S_ISREG(os.fstat(stream.fileno()).st_mode)
    except (OSError, ValueError, AttributeError):
        return True


@contextmanager
def stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """Within: SIGTERM and SIGINT call `stop()` (a second SIGINT interrupts as usual); the
    previous handlers afterwards. Outside the main thread: nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if signum == signal.SIGINT:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        stop()

    saved = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, old in saved.items():
            signal.signal(sig, old)


class Source:
    """One input of a Feed: any number of streams (or TCP connections), each read by a thread
    with `read(stream) -> items`, into one bounded queue (a slow consumer holds the readers)."""

    def __init__(self, feed: "Feed", name: str, read: Callable[[IO[bytes]], Iterable[Any]],
                 key: Callable[[Any], int] | None, maxsize: int) -> None:
        self.feed, self.name, self.read, self.key = feed, name, read, key
        self.q: queue.Queue = queue.Queue(maxsize)
        self.open = 0  # streams (and listeners) not ended; changed under _lock
        self.live = False  # some stream is fed as it happens (then a head waits at most wait_s)
        self._lock = threading.Lock()
        # consumer side (Feed.events only)
        self.head: Any = _NONE
        self.head_key: int | None = None
        self.last_key: int | None = None  # key of the item handed on last
        self.hold_until: float | None = None
        self.idle = False  # quiet for longer than a live head would wait for it

    def add_stream(self, stream: IO[bytes], on_end: Callable[[], None] | None = None,
                   live: bool | None = None) -> None:
        """Read `stream` (live: fed as it happens; default: anything but a file on disk)."""
        self.add_items(lambda: self.read(stream), is_live(stream) if live is None else live, on_end)

    def add_items(self, make_items: Callable[[], Iterable[Any]], live: bool = False,
                  on_end: Callable[[], None] | None = None) -> None:
        """Items of `make_items()`, read by a thread of their own."""
        with self._lock:
            self.open += 1
            self.live = self.live or live

        def pump() -> None:
            try:
                for item in make_items():
                    if not self._put(item):
                        return
            except Exception as e:  # a reset connection, a closed stream: this stream ends
                if not self.feed.stop.is_set():
                    self.feed.note(f"{self.name}: input ended: {e.strerror if isinstance(e, OSError) and e.strerror else e}")
            finally:
                if on_end is not None:
                    on_end()
                self._put(_END)

        threading.Thread(target=pump, name=f"feed-{self.name}", daemon=True).start()

    def listen(self, host: str, port: int) -> tuple[str, int]:
        """Accept TCP connections on host:port, each one a stream; the bound address. The source
        never ends on its own then."""
        server = socket.create_server((host, port))
        self.feed._servers.append(server)
        with self._lock:
            self.open += 1
            self.live = True

        def accept() -> None:
            while not self.feed.stop.is_set():
                try:
                    conn, _ = server.accept()
                except OSError:
                    return
                self.add_stream(conn.makefile("rb"), on_end=conn.close, live=True)

        threading.Thread(target=accept, name=f"feed-{self.name}-accept", daemon=True).start()
        return server.getsockname()[:2]

    def _put(self, item: Any) -> bool:
        while not self.feed.stop.is_set():
            try:
                self.q.put(item, timeout=0.2)
            except queue.Full:
                continue
            self.feed.arrived.set()
            return True
        return False

    def _pull(self) -> None:
        while self.head is _NONE:
            try:
                item = self.q.get_nowait()
            except queue.Empty:
                return
            if item is _END:
                with self._lock:
                    self.open -= 1
                continue
            self.head, self.idle = item, False
            self.head_key = self.key(item) if self.key is not None else None

    @property
    def ended(self) -> bool:
        return self.head is _NONE and self.open == 0 and self.q.empty()


class Feed:
    """Sources merged into one sequence of (source name, item) for one consumer thread."""

    def __init__(self, note: Callable[[str], None] = lambda msg: None) -> None:
        self.note = note
        self.sources: list[Source] = []
        self.arrived = threading.Event()
        self.stop = threading.Event()
        self._servers: list[socket.socket] = []

    def source(self, name: str, read: Callable[[IO[bytes]], Iterable[Any]],
               key: Callable[[Any], int] | None = None, maxsize: int = 64) -> Source:
        """A new input; `key(item)` (called in the order the items are taken, so it may keep
        state) orders it against the other keyed sources."""
        s = Source(self, name, read, key, maxsize)
        self.sources.append(s)
        return s

    def events(self, tick: Callable[[], None], period_s: float,
               wait_s: float | None = None) -> Iterator[tuple[str, Any]]:
        """(source name, item) as they come; `tick()` at least every `period_s` while waiting.
        Keyed sources are merged by key: the head with the smallest key goes once every other
        keyed source has an item waiting, has handed on one with a key at least as large, or has
        ended. A head from files waits for that as long as it takes (a replay stays in step); a
        head from a live source waits at most `wait_s` for a quiet one (None: as long as it
        takes), which then holds no live head back until it delivers again. Ends when every
        source has ended, or on close() once what had arrived is handed on."""
        idle_since = time.monotonic()
        while True:
            stopping = self.stop.is_set()  # then hand on what has arrived, in order, and end
            self.arrived.clear()
            for s in self.sources:
                s._pull()
            heads = [s for s in self.sources if s.head is not _NONE]
            if not heads and (stopping or all(s.ended for s in self.sources)):
                return
            go, hold = self._choose(heads, None if stopping else wait_s, stopping)
            if go is not None:
                item, go.head = go.head, _NONE
                go.last_key, go.hold_until = go.head_key, None
                yield go.name, item
                idle_since = time.monotonic()
                continue
            now = time.monotonic()
            left = period_s - (now - idle_since)
            if left <= 0:
                tick()
                idle_since = time.monotonic()
                continue
            self.arrived.wait(left if hold is None else min(left, hold))

    def _choose(self, heads: list[Source], wait_s: float | None,
                stopping: bool) -> tuple[Source | None, float | None]:
        """The source whose head goes now, or (None, seconds until a live head stops waiting)."""
        for s in heads:
            if s.key is None:
                return s, None
        if not heads:
            return None, None
        s = min(heads, key=_head_key)
        top = _head_key(s)
        if stopping:
            return s, None
        blockers = [b for b in self.sources
                    if b is not s and b.key is not None and b.head is _NONE and b.open > 0
                    and (b.last_key is None or b.last_key < top) and not (s.live and b.idle)]
        if not blockers:
            return s, None
        if not s.live or wait_s is None:
            return None, None
        now = time.monotonic()
        if s.hold_until is None:
            s.hold_until = now + wait_s
        if now >= s.hold_until:
            for b in blockers:
                b.idle = True
            return s, None
        return None, s.hold_until - now

    def close(self) -> None:
        """Stop: listeners are closed, readers stop, events() hands on what has arrived and ends."""
        self.stop.set()
        self.arrived.set()
        for server in self._servers:
            server.close()


class LineFeed(Feed):
    """`add_stream(f)` / `listen(host, port)` feed batches of lines; `batches()` yields them."""

    def __init__(self) -> None:
        super().__init__()
        self._lines = self.source("lines", read_batches)

    def add_stream(self, stream: IO[bytes], on_end: Callable[[], None] | None = None) -> None:
        self._lines.add_stream(stream, on_end)

    def listen(self, host: str, port: int) -> tuple[str, int]:
        """Accept TCP connections; each one is a stream of lines. The bound address."""
        return self._lines.listen(host, port)

    def batches(self, tick: Callable[[], None], period_s: float) -> Iterator[list[bytes]]:
        """Batches as they come; `tick()` at least every `period_s`; ends when every stream has
        ended (never while listening) or on close()."""
        for _, batch in self.events(tick, period_s):
            yield batch


def _head_key(s: Source) -> int:
    """The key of a keyed source's head (set together with the head)."""
    assert s.head_key is not None
    return s.head_key
