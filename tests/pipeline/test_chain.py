"""``make all``: what exists runs, what does not is named, what is up to date is reused."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline import chain
from tests.pipeline.test_capture import SHORT


def test_chain_captures_then_reuses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paths = [f"paths.{k}={tmp_path / k}" for k in ("interim", "processed")]
    args = [f"paths.raw={tmp_path}", *paths, "sessions=[c1]", "sessions_protocol=sweep"]
    args += [*SHORT, "align.plot=false"]
    assert chain.main(args) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "c1.mcap").is_file()
    assert "session c1" in out
    assert "not built yet" in out  # later stages are named, not skipped in silence
    mtime = (tmp_path / "c1.mcap").stat().st_mtime_ns
    assert (tmp_path / "processed" / "c1.parquet").is_file()  # extract and align ran on it
    assert chain.main(args) == 0
    out = capsys.readouterr().out
    assert "exists, reused" in out
    assert "extract c1: up to date, reused" in out and "align c1: up to date, reused" in out
    assert (tmp_path / "c1.mcap").stat().st_mtime_ns == mtime
