"""Two writers of one output at once: the output is always one whole version, never a mix.

Real processes racing on the same file through the stages' own atomic writers; and a study's
report folder, written under its lock and replaced whole.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from pathlib import Path

import pandas as pd
import pytest

from pipeline.dataset import read_processed, write_processed
from pipeline.files import study_folder, write_json, write_parquet, write_study
from tests.helpers.processed import processed_frame


def _write_many(kind: str, path: str, writer: int, n: int) -> None:
    for i in range(n):
        if kind == "processed":
            df = processed_frame(Path(path).stem, n=200)
            df["t_s"] = float(writer)
            write_processed(df, path)
        elif kind == "parquet":
            write_parquet(Path(path), pd.DataFrame({"writer": [writer] * 500, "i": range(500)}))
        else:
            write_json(Path(path), {"writer": writer, "i": i, "pad": "x" * 5000})


@pytest.mark.parametrize("kind", ["processed", "parquet", "json"])
def test_two_writers_leave_one_whole_output(tmp_path: Path, kind: str) -> None:
    path = tmp_path / ("s.parquet" if kind != "json" else "s.json")
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_write_many, args=(kind, str(path), w, 40)) for w in (1, 2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]  # neither lost its temporary to the other
    if kind == "processed":
        df = read_processed(path)
        assert len(df) == 200 and df["t_s"].nunique() == 1
    elif kind == "parquet":
        df = pd.read_parquet(path)
        assert len(df) == 500 and df["writer"].nunique() == 1
    else:
        import json

        assert json.loads(path.read_text())["writer"] in (1, 2)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporaries left


# -- a study's report folder --------------------------------------------------------------------
def test_a_study_folder_keeps_the_other_modes_files_and_replaces_its_own(tmp_path: Path) -> None:
    out = tmp_path / "reports" / "study"
    with study_folder(out) as tmp:
        (tmp / "table.md").write_text("first")
    with study_folder(out) as tmp:  # another mode of the same study
        (tmp / "other.md").write_text("other mode")
    with study_folder(out) as tmp:
        (tmp / "table.md").write_text("second")
    assert {p.name: p.read_text() for p in out.iterdir()} == {
        "table.md": "second",
        "other.md": "other mode",
    }
    assert sorted(p.name for p in out.parent.iterdir()) == ["study"]  # no lock, no temporary


def test_a_failed_study_leaves_its_folder_as_it_was(tmp_path: Path) -> None:
    out = tmp_path / "study"
    with study_folder(out) as tmp:
        (tmp / "table.md").write_text("kept")
        (tmp / "metrics.json").write_text("{}")
    with pytest.raises(ZeroDivisionError), study_folder(out) as tmp:
        (tmp / "table.md").write_text("half of a new set")
        1 / 0  # noqa: B018 (the study failing between its files)
    assert {p.name: p.read_text() for p in out.iterdir()} == {
        "table.md": "kept",
        "metrics.json": "{}",
    }
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]


def test_a_second_writer_of_a_study_folder_is_refused_naming_the_first(tmp_path: Path) -> None:
    out = tmp_path / "study"
    with study_folder(out) as tmp:
        (tmp / "table.md").write_text("first")
        refused = pytest.raises(RuntimeError, match=rf"{out}: another run \(pid {os.getpid()}\)")
        with refused, study_folder(out):
            pass
    assert (out / "table.md").read_text() == "first"


def test_a_study_writes_its_page_and_figures_and_a_page_alone_keeps_the_figures(tmp_path) -> None:
    out = tmp_path / "study"
    write_study(out, "| a |", {"rmse_deg": 0.5})
    assert (out / "table.md").read_text() == "| a |\n"
    assert json.loads((out / "metrics.json").read_text()) == {"rmse_deg": 0.5}
    write_study(out, "| b |\n", None, "other.md")  # a page rewritten from figures on disk
    assert (out / "other.md").read_text() == "| b |\n"
    assert json.loads((out / "metrics.json").read_text()) == {"rmse_deg": 0.5}
