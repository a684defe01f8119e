"""``built_once``: data the xdist workers share is built by one of them, whole."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from tests.helpers.shared import built_once


def test_concurrent_callers_build_once_and_read_the_same_files(tmp_path: Path) -> None:
    builds: list[int] = []
    start = threading.Barrier(3)

    def build(folder: Path) -> None:
        builds.append(threading.get_ident())
        (folder / "data.txt").write_text("whole")

    got: list[Path] = []

    def caller() -> None:
        start.wait()  # all three ask at once; the flock makes two of them wait
        got.append(built_once(tmp_path / "shared", build))

    threads = [threading.Thread(target=caller) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(builds) == 1 and got == [tmp_path / "shared"] * 3
    assert (tmp_path / "shared" / "data.txt").read_text() == "whole"


def test_a_build_that_stopped_halfway_is_built_again_from_scratch(tmp_path: Path) -> None:
    def broken(folder: Path) -> None:
        (folder / "half.txt").write_text("half")
        raise RuntimeError("stopped")

    with pytest.raises(RuntimeError, match="stopped"):
        built_once(tmp_path / "shared", broken)
    out = built_once(tmp_path / "shared", lambda f: (f / "data.txt").write_text("whole"))
    assert sorted(p.name for p in out.iterdir()) == ["data.txt"]  # nothing of the broken one
    # Finished: a later caller reads it without building.
    assert built_once(out, lambda f: pytest.fail("built twice")) == out
