"""SIGINT/SIGTERM as a clean shutdown, so a killed capture still finishes its recording."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator, Sequence
from types import FrameType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pipeline.recording_writer import RecordingWriter


class RecordingInterrupted(KeyboardInterrupt):
    """Raised by :func:`finish_on_signals` when SIGINT/SIGTERM arrives; a ``KeyboardInterrupt``
    so that capture loops already handling Ctrl-C handle ``kill`` the same way."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


@contextlib.contextmanager
def finish_on_signals(
    writer: RecordingWriter | None = None,
    signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
) -> Iterator[None]:
    """Turn SIGINT/SIGTERM into :class:`RecordingInterrupted` so ``finally`` blocks run.

    The first signal raises in the main thread (deferred until a write in progress has
    completed, so the open chunk is never left half-built); later ones are ignored so that a
    second Ctrl-C cannot interrupt finishing the file. On exit, ``writer`` (if given) is closed
    and the previous handlers are restored. Call from the main thread.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "s.mcap"
    >>> from pipeline.recording import RecordingWriter
    >>> with RecordingWriter(path, session="demo") as w, finish_on_signals(w):
    ...     pass  # capture loop
    """
    fired = False

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal fired
        if fired:
            return
        fired = True
        if writer is not None and writer._busy:
            writer._pending_signal = signum
            return
        raise RecordingInterrupted(signum)

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    except BaseException as exc:
        if writer is not None:
            writer._note_stop(exc)
        raise
    finally:
        try:
            if writer is not None:
                writer.close()
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
