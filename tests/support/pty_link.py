"""A null-modem cable between two pseudo-terminals, for Modbus RTU without hardware: what one
side writes to device `a` comes out of device `b` and back (a small relay thread; no socat).

    with PtyLink() as link:   # link.a, link.b: e.g. /dev/pts/3 and /dev/pts/4
        ... server on link.a, client on link.b ...
"""
from __future__ import annotations

import os
import select
import threading
import tty


class PtyLink:
    def __init__(self) -> None:
        self._m1, self._s1 = os.openpty()
        self._m2, self._s2 = os.openpty()
        for fd in (self._s1, self._s2):
            tty.setraw(fd)
        self.a, self.b = os.ttyname(self._s1), os.ttyname(self._s2)
        self._r, self._w = os.pipe()  # wakes the relay to stop
        self._thread = threading.Thread(target=self._relay, name="pty-link", daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        peer = {self._m1: self._m2, self._m2: self._m1}
        while True:
            ready, _, _ = select.select([self._m1, self._m2, self._r], [], [])
            if self._r in ready:
                return
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:  # nobody has the other end open right now
                    continue
                if data:
                    os.write(peer[fd], data)

    def close(self) -> None:
        if self._thread.is_alive():
            os.write(self._w, b"x")
            self._thread.join(timeout=2.0)
        for fd in (self._m1, self._s1, self._m2, self._s2, self._r, self._w):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "PtyLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
