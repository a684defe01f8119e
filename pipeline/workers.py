"""Worker processes that die with their stage, and temporaries a killed stage leaves behind.

:func:`remove_stale_temporaries` clears the temporaries of atomic writes
(:func:`pipeline.files.private_tmp`) that dead processes left.

A SIGKILLed stage runs no ``finally``: its pool workers (extract's frame decoders, train's and
evaluate's fits, each a few hundred MB) would wait for work that never comes, for minutes. Each
worker therefore watches its parent: :func:`watch_parent`, the pool's ``initializer``
(:func:`dies_with_this_process`), starts a daemon thread that ends the worker with
``os._exit`` as soon as its parent process is gone (the worker is re-parented, so
``os.getppid()`` changes). Polling, not Linux's ``PR_SET_PDEATHSIG``: that signal follows the
*thread* that forked the worker, and pools fork from helper threads that may end first.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from pathlib import Path
from typing import Any

#: How often a worker looks for its parent, s: how long an orphan can outlive its stage.
POLL_S = 0.2
_watching: int | None = None


def watch_parent(parent_pid: int, poll_s: float = POLL_S) -> None:
    """In a worker: exit as soon as ``parent_pid`` is no longer this process's parent.

    Idempotent; does nothing in the parent itself (a pool of one job runs tasks in-process).
    """
    global _watching
    if os.getpid() == parent_pid or _watching == parent_pid:
        return
    _watching = parent_pid
    if os.getppid() != parent_pid:  # the parent died before the watch began
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def dies_with_this_process() -> dict[str, Any]:
    """``initializer``/``initargs`` for a pool (``ProcessPoolExecutor``, joblib's loky
    ``Parallel``) whose workers must exit when this process dies."""
    return {"initializer": watch_parent, "initargs": (os.getpid(),)}


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (signal 0 probes without sending anything)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder: Path, pattern: str) -> list[Path]:
    """Remove ``folder/pattern`` entries named ``*-<pid>`` whose process is gone; return them.

    A temporary of a process still running (a concurrent stage) is left alone.
    """
    removed = []
    for path in sorted(Path(folder).glob(pattern)):
        tail = path.name.rsplit("-", 1)[-1]
        if tail.isdigit() and int(tail) != os.getpid() and pid_alive(int(tail)):
            continue
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            try:
                path.unlink(missing_ok=True)
            except OSError:  # a read-only folder: the stage's own write will say so
                continue
        removed.append(path)
    return removed
