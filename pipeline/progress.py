"""Progress for the stages: a tqdm bar on a terminal, one line per stage or job in a log.

:func:`progress_bar` gives a tqdm bar only when both stdout and stderr are terminals, otherwise
a :class:`LineProgress` that prints one line when the job ends (``<desc>: <n>/<total> <unit> in
<s> s``); nested bars are left out of a log. ``FIBERCAL_PROGRESS=bars|lines`` overrides the
choice: bars redrawn in place are unreadable in a file or a pipe (``make all > log``, CI).
See docs/pipeline.md (train).
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from tqdm import tqdm


def interactive() -> bool:
    """Whether progress may redraw lines: stdout and stderr are both terminals.

    ``FIBERCAL_PROGRESS=bars`` (or ``lines``) forces one or the other, e.g. for a caller that
    reads tqdm's counters from a pipe.
    """
    forced = os.environ.get("FIBERCAL_PROGRESS", "").strip().lower()
    if forced in ("bars", "lines"):
        return forced == "bars"
    try:
        return sys.stdout.isatty() and sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed streams
        return False


class LineProgress:
    """The subset of tqdm the stages use, printing one line when closed."""

    def __init__(self, total: float | None, desc: str, unit: str, disable: bool) -> None:
        self.total, self.desc, self.unit, self.disable = total, desc, unit, disable
        self.n: float = 0
        self._t0 = time.perf_counter()
        self._closed = False

    def update(self, n: float = 1) -> None:
        self.n += n

    def refresh(self) -> None:
        pass

    def set_postfix(self, *args: Any, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        if self._closed or self.disable:
            self._closed = True
            return
        self._closed = True
        done = f"{self.n:g}" if self.total is None else f"{self.n:g}/{self.total:g}"
        print(f"{self.desc}: {done} {self.unit} in {time.perf_counter() - self._t0:.1f} s")
        sys.stdout.flush()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress_bar(
    total: float | None = None,
    desc: str = "",
    unit: str = "it",
    disable: bool = False,
    nested: bool = False,
    **kwargs: Any,
) -> Any:
    """A tqdm bar on a terminal, else a :class:`LineProgress` (nothing at all if ``nested``)."""
    if interactive():
        return tqdm(total=total, desc=desc, unit=unit, disable=disable, **kwargs)
    return LineProgress(total, desc, unit, disable=disable or nested)
