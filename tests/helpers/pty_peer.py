"""Test helper: a device behind a pseudo-terminal, answering from a thread.

The driver under test opens ``peer.port`` with the real vendor SDK and pyserial; the thread
reads the pty master, hands the bytes to the device's :meth:`PtyPeer._parse` and writes its
replies back. :mod:`tests.helpers.dxl_peer` and :mod:`tests.helpers.robotiq_peer` are two.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import tty
from typing import Self


class PtyPeer:
    """The pty, the answering thread and its lifecycle; a device supplies ``_parse`` (the
    replies to what arrived in ``_buf``), and may move between reads (``_move``) or refuse
    bytes that cannot be its packets (``_accepts``). Use as a context manager."""

    def __init__(self, name: str) -> None:
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)
        self.port = os.ttyname(self.slave_fd)
        self.answering = True
        self.lock = threading.Lock()
        self._buf = bytearray()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        assert not self._thread.is_alive(), f"{self._thread.name} thread did not stop"
        for fd in (self.master_fd, self.slave_fd):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master_fd], [], [], 0.002)
            self._move()
            if not ready:
                continue
            try:
                chunk = os.read(self.master_fd, 4096)
            except OSError:
                return  # the slave side went away
            if not self._accepts():
                continue
            self._buf.extend(chunk)
            for reply in self._parse():
                if self.answering:
                    os.write(self.master_fd, reply)

    def _accepts(self) -> bool:
        return True

    def _move(self) -> None:
        return None

    def _parse(self) -> list[bytes]:
        raise NotImplementedError
