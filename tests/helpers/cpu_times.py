"""CPU seconds per test, its subprocesses included, written when ``FIBERCAL_TEST_CPU`` names a file.

``--durations`` gives wall time, which on a busy machine says little and misses the stages a
test runs as commands. Each test's setup, call and teardown are timed together: the process's
own CPU (``time.process_time``) plus that of its children it waited for
(``RUSAGE_CHILDREN``). A session or module fixture counts in the first test that uses it, its
teardown in the last. Every process (controller and xdist workers) appends one JSON line per
test, and one per process for what ran outside the tests (start-up, imports, collection), to
the file; ``python -m tests.helpers.cpu_times <file>`` sums them per file.
"""

from __future__ import annotations

import json
import os
import resource
import sys
import time
from collections import defaultdict
from collections.abc import Generator
from pathlib import Path

import pytest

ENV = "FIBERCAL_TEST_CPU"


def _cpu_s() -> tuple[float, float]:
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time(), children.ru_utime + children.ru_stime


class CpuTimes:
    """Appends each test's CPU seconds to ``out``."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.in_tests_s = 0.0

    def _write(self, row: dict[str, object]) -> None:
        # One write per line in append mode: the workers' lines do not interleave.
        with open(self.out, "a") as f:
            f.write(json.dumps(row) + "\n")

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(self, item: pytest.Item) -> Generator[None, None, None]:
        own0, kids0 = _cpu_s()
        wall0 = time.perf_counter()
        yield
        own1, kids1 = _cpu_s()
        row = {
            "test": item.nodeid,
            "own_s": round(own1 - own0, 3),
            "children_s": round(kids1 - kids0, 3),
            "wall_s": round(time.perf_counter() - wall0, 3),
            "worker": os.environ.get("PYTEST_XDIST_WORKER", "main"),
            "end_s": round(time.time(), 3),  # when each worker ran out of files
        }
        self.in_tests_s += (own1 - own0) + (kids1 - kids0)
        self._write(row)

    def pytest_sessionfinish(self) -> None:
        own, kids = _cpu_s()
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        self._write({"process": worker, "outside_tests_s": round(own + kids - self.in_tests_s, 3)})


def register(config: pytest.Config) -> None:
    """Record per-test CPU when ``FIBERCAL_TEST_CPU`` is set (called from ``tests/conftest.py``)."""
    out = os.environ.get(ENV)
    if out:
        config.pluginmanager.register(CpuTimes(Path(out)), "fibercal-cpu-times")


def summary(path: Path, top: int = 25) -> str:
    """Per-file and per-test CPU seconds from a ``FIBERCAL_TEST_CPU`` file, largest first."""
    files: dict[str, float] = defaultdict(float)
    tests: list[tuple[float, str]] = []
    outside: list[tuple[str, float]] = []
    for line in path.read_text().splitlines():
        row = json.loads(line)
        if "process" in row:
            outside.append((row["process"], row["outside_tests_s"]))
            continue
        cpu_s = row["own_s"] + row["children_s"]
        files[row["test"].split("::")[0]] += cpu_s
        tests.append((cpu_s, row["test"]))
    total_s = sum(files.values())
    lines = [f"{'CPU s':>8}  file ({len(files)} files, {total_s:.1f} s in tests)"]
    lines += [f"{s:8.1f}  {f}" for f, s in sorted(files.items(), key=lambda kv: -kv[1])[:top]]
    lines += ["", f"{'CPU s':>8}  test"]
    lines += [f"{s:8.1f}  {t}" for s, t in sorted(tests, reverse=True)[:top]]
    lines += ["", "outside the tests (start-up, imports, collection), CPU s:"]
    lines += [f"{s:8.1f}  {p}" for p, s in sorted(outside)]
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(Path(sys.argv[1]), top=int(sys.argv[2]) if len(sys.argv) > 2 else 25))
