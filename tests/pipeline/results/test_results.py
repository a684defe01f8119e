"""make results: the reports' tables in one dated reports/results.md, missing ones named."""

from __future__ import annotations

import datetime
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.config import compose
from pipeline.control import available_controllers
from pipeline.results import COPIED, NOT_RUN, format_summary, run, write_results

ROOT = Path(__file__).resolve().parents[3]
TODAY = datetime.date(2024, 5, 2)
#: Noon UTC: the same calendar date in every time zone from UTC-11 to UTC+11.
WRITTEN = datetime.datetime(2024, 4, 30, 12, tzinfo=datetime.UTC).timestamp()


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    os.utime(path, (WRITTEN, WRITTEN))
    return path


EVALUATE_MD = """# Evaluation of run `fibercal-both`

Sessions: twin-s1, twin-s2.

## theta_total_deg

| method | random vs truth |
|---|---|
| model | 0.50 |

## Figures

![regression.png](regression.png)
"""

TWIN_MD = """# Digital twin vs the thesis (rig.seed=0)

| relation | twin's value | within tolerance? |
|---|---|---|
| bend loss | 0.30 | yes |
"""

CONTROL_JSON = {
    "controller": "posture",
    "module": "feedback.posture",
    "rig": "twin",
    "seed": 0,
    "stopped_reason": None,
    "n_samples": 400,
    "metrics": {"rmse_truth_deg": 1.234567891, "max_error_deg": None},
    "calibration": {"theta_total_deg": "calibrated"},
}


@pytest.fixture
def reports(tmp_path: Path) -> Path:
    out = tmp_path / "reports"
    _write(out / "fibercal-both" / "report.md", EVALUATE_MD)
    _write(out / "twin" / "twin_report.md", TWIN_MD)
    _write(out / "control" / "posture" / "metrics.json", json.dumps(CONTROL_JSON))
    return out


def test_the_reports_are_copied_under_their_source_and_date(reports: Path) -> None:
    summary = write_results(
        reports, ["posture", "force"], today=TODAY, software_version="1.2.3", commit="abc123"
    )
    text = (reports / "results.md").read_text()
    lines = text.splitlines()
    assert summary.path == reports / "results.md"
    assert lines[0] == "# Results"
    assert lines[2] == "Written 2024-05-02 by `make results`: fibercal 1.2.3, commit abc123."
    # One row per report: copied with the report's own date, or the command that writes it.
    assert (
        "| Evaluation of run `fibercal-both` | `fibercal-both/report.md` | 2024-04-30 | copied |"
    ) in lines
    assert (
        "| Anti-slip grasping | `grasp/grasp_report.md` | - | not run: `make grasp-report` |"
    ) in lines
    assert (
        "| Controller `force` | `control/force/metrics.json` | - | "
        'not run: `make control ARGS="controller=force"` |'
    ) in lines
    assert (
        "| New sessions | `new_session/table.md` | - | not run: `make study-new-session` |"
    ) in lines
    states = {s.title: s.state for s in summary.sources}
    assert states["Evaluation of run `fibercal-both`"] == COPIED
    assert states["Digital twin against the thesis"] == COPIED
    assert states["Controller `posture`"] == COPIED
    assert states["Stick / pre-slip / slip"] == NOT_RUN
    # A report's title heads its section, its headings go one level down, its table is whole,
    # and its figures are linked from reports/ (where results.md is).
    i = lines.index("## Evaluation of run `fibercal-both`")
    assert lines[i + 2] == (
        "From [fibercal-both/report.md](fibercal-both/report.md), written 2024-04-30."
    )
    assert lines[i + 4 : i + 12] == [
        "Sessions: twin-s1, twin-s2.",
        "",
        "### theta_total_deg",
        "",
        "| method | random vs truth |",
        "|---|---|",
        "| model | 0.50 |",
        "",
    ]
    assert "[regression.png](fibercal-both/regression.png)" in lines
    assert "## Digital twin vs the thesis (rig.seed=0)" in lines
    assert "| bend loss | 0.30 | yes |" in lines
    # The control stage writes JSON only: its figures become a table, as the report holds them.
    i = lines.index("## Controller `posture`")
    assert lines[i + 4 : i + 13] == [
        "| quantity | value |",
        "|---|---|",
        "| rig | twin |",
        "| rig seed | 0 |",
        "| stopped | no (completed) |",
        "| samples | 400 |",
        "| estimator theta_total_deg | calibrated |",
        "| rmse_truth_deg | 1.23457 |",
        "| max_error_deg | n/a |",
    ]
    assert "## Controller `force`" not in lines  # not run: a row above, no section


def test_the_same_reports_give_the_same_file(reports: Path) -> None:
    kw = {"today": TODAY, "software_version": "1.2.3", "commit": None}
    write_results(reports, ["posture"], **kw)
    first = (reports / "results.md").read_bytes()
    write_results(reports, ["posture"], **kw)
    assert (reports / "results.md").read_bytes() == first
    assert b"no git commit (not run from a git checkout)" in first
    assert not list(reports.glob("results.md.tmp-*"))


def test_an_unreadable_report_is_named_not_fatal(reports: Path) -> None:
    _write(reports / "control" / "posture" / "metrics.json", "{not json")
    summary = write_results(reports, [], today=TODAY, software_version="1", commit="c")
    (bad,) = [s for s in summary.sources if s.title == "Controller `posture`"]
    assert bad.state.startswith("unreadable: ")
    row = next(r for r in (reports / "results.md").read_text().splitlines() if "`posture`" in r)
    assert row.startswith(
        "| Controller `posture` | `control/posture/metrics.json` | 2024-04-30 | unreadable: "
    )
    assert row.endswith('; rerun `make control ARGS="controller=posture"` |')


def test_with_nothing_run_every_report_says_which_command_writes_it(tmp_path: Path) -> None:
    summary = run(compose([f"paths.reports={tmp_path / 'r'}"]), today=TODAY, commit="abc")
    assert summary.path == tmp_path / "r" / "results.md"
    assert all(s.state == NOT_RUN for s in summary.sources)
    commands = [s.command for s in summary.sources]
    assert commands[:4] == [
        "make evaluate",
        "make twin-report",
        "make grasp-report",
        "make tactile-report",
    ]
    for name in available_controllers():
        assert f'make control ARGS="controller={name}"' in commands
    assert commands[-14:] == [
        "make study-new-session",
        "make study-fibre",
        "make study-fibre-contact",
        "make study-present-load",
        "make study-hood-springs",
        "make study-daily-path",
        "make study-session-model",
        "make study-routine-trust",
        "make study-direction",
        "make study-mountings",
        "make study-touch",
        "make study-replicates",
        "make study-fig8",
        "make study-recipe-labels",
    ]
    # Every study of the Makefile is on the page, by the command the Makefile knows, but the
    # one that only prints its tables (study-unseen).
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^(study-[\w-]+):", makefile, flags=re.MULTILINE))
    assert {c.removeprefix("make ") for c in commands[-14:]} == targets - {"study-unseen"}
    text = summary.path.read_text()
    assert text.count("not run: `make ") == len(summary.sources)
    assert "\n## " not in text  # no section without a report behind it
    lines = format_summary(summary).splitlines()
    assert lines[0] == f"results -> {summary.path}: 0 of {len(summary.sources)} reports copied"


@pytest.mark.slow
def test_the_entry_point_writes_the_file(reports: Path, tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "pipeline.results", f"paths.reports={reports}",
         f"hydra.run.dir={tmp_path / 'h'}"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"results -> {reports / 'results.md'}: 3 of ")
    text = (reports / "results.md").read_text()
    assert f"Written {datetime.date.today().isoformat()} by `make results`" in text
    assert "## Controller `posture`" in text
