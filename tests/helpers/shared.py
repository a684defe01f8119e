"""Test data built once per test run and shared by every pytest-xdist worker.

A session fixture is built once per worker: with two workers, data both need would be built
twice. ``built_once`` builds it into a folder under the controller's base temp (each worker's
base temp is a subfolder of it, and pytest removes old base temps itself); the first worker
builds it while holding an ``flock``, and the others wait for that lock, then read it. Without
xdist the folder is this process's own base temp.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest


def shared_dir(tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    """``<the run's base temp>/shared-<name>``, the same path in every worker of the run."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the controller's base temp: every worker's is a subfolder of it
    return base / f"shared-{name}"


def built_once(folder: Path, build: Callable[[Path], None]) -> Path:
    """``build(folder)`` unless another process of the run finished it; return ``folder``.

    Blocks while another worker builds it. Callers must treat the folder as read-only (copy it
    before changing anything): every worker reads the same files.
    """
    folder.parent.mkdir(parents=True, exist_ok=True)
    # Beside the folder, not in it: the folder holds only what ``build`` wrote. Written last, so
    # a folder without it (a worker stopped mid-build) is built again from scratch.
    complete = folder.with_name(folder.name + ".complete")
    with open(folder.with_name(folder.name + ".lock"), "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, or the process dies
        try:
            if not complete.is_file():
                shutil.rmtree(folder, ignore_errors=True)
                folder.mkdir()
                build(folder)
                complete.touch()
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return folder
