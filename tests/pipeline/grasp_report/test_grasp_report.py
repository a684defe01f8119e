"""The grasping report: the thesis's Fig. 13 and Figs. 16-17 reproduced on the twin, and the three
controllers side by side in ``metrics.json``."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import pytest

from pipeline.config import compose
from pipeline.grasp_report import Row, format_summary, needs_run, rows_from_runs, run
from pipeline.grasp_report.robustness import RobustCase, Robustness, robust_counts, run_robustness
from pipeline.grasp_report.runs import Runs, run_all
from rig.config import load_rig_config

FIG8_LEVEL = "Fig. 8a: slip compensation holds the intensity level"
ROBUST = "Ch. II 5: MRAC more robust than compensation as weight is added"


@pytest.fixture(scope="module")
def runs() -> Runs:
    """Every scenario under every controller on the default twin, seed 0, once."""
    return run_all(load_rig_config("twin"), seed=0)


@pytest.fixture(scope="module")
def study() -> Robustness:
    """One object of the robustness grid, the heaviest fill at Table 3's friction (~2 s)."""
    return run_robustness(
        load_rig_config("twin"), seed=0, cases=[RobustCase(1.0, 0.8)], variants=("mrac", "slip")
    )


def test_report_runs_every_grasp_config_and_judges_every_claim(
    tmp_path: Path, runs: Runs, study: Robustness
) -> None:
    # The composed default config is the same twin and seed as the fixture's runs.
    cfg = compose([f"paths.reports={tmp_path}"])
    assert cfg.rig.seed == 0 and cfg.rig.kind == "twin"
    assert needs_run(cfg)
    result = run(cfg, runs, study)
    assert not needs_run(cfg)
    out = tmp_path / "grasp"
    assert Path(result["out_dir"]) == out
    for name in ("fig13_table3.png", "fig16_17_bottle.png", "grasp_report.md", "metrics.json"):
        assert (out / name).stat().st_size > 1000 or name.endswith((".md", ".json"))
    claims = {r["figure"]: r["ok"] for r in result["rows"]}
    said = format_summary(result).splitlines()
    assert [line[:3] for line in said[:-1]] == ["ok " if ok else "NO " for ok in claims.values()]
    assert said[-1] == f"wrote {out}/metrics.json, robustness.json, grasp_report.md, 2 plots"
    # Every claim met but Fig. 8's level: the twin's pad darkens with the load it carries.
    assert len(claims) == 10, claims
    assert {k for k, v in claims.items() if not v} == {FIG8_LEVEL}, claims
    text = (out / "grasp_report.md").read_text()
    assert text.count("| met |") == 9 and text.count("| NOT met |") == 1
    # The heavy fill: MRAC holds inside the band, the compensation does not.
    assert robust_counts(study) == {"mrac": 1, "slip": 0}
    rows = json.loads((out / "robustness.json").read_text())
    assert {r["variant"]: r["ok"] for r in rows} == {"mrac": True, "slip": False}
    assert "| 1.50 | 800 | 25.0 | mrac | yes |" in text

    # metrics.json: exactly {scenario: {controller: {the three keys}}}.
    table = json.loads((out / "metrics.json").read_text())
    assert set(table) == {"table3", "bottle"}
    for scenario in table.values():
        assert set(scenario) == {"none", "slip", "mrac"}
        for figures in scenario.values():
            assert set(figures) == {"tracking_rmse_mm", "slip_mm", "drop_time_s"}
            assert figures["drop_time_s"] is None or figures["drop_time_s"] > 0
            assert math.isfinite(figures["tracking_rmse_mm"]) and figures["slip_mm"] >= 0
    # What separates each controller from none, as the table shows it.
    t3, bottle = table["table3"], table["bottle"]
    assert t3["mrac"]["tracking_rmse_mm"] < 0.1 * t3["none"]["tracking_rmse_mm"]
    assert t3["slip"]["slip_mm"] < 0.5 * t3["none"]["slip_mm"]
    assert bottle["mrac"]["tracking_rmse_mm"] < 0.25 * bottle["none"]["tracking_rmse_mm"]
    assert bottle["none"]["drop_time_s"] is not None
    assert bottle["slip"]["drop_time_s"] is None and bottle["mrac"]["drop_time_s"] is None
    assert "| bottle | none |" in text


def test_a_missed_figure_is_reported_as_such(runs: Runs) -> None:
    # The table must be able to say NO: feed it the real runs with the MRAC figure broken.
    broken = copy.copy(runs["bottle"]["mrac"])
    broken.metrics = {**broken.metrics, "max_abs_slip_rate_after_impact_mm_s": 0.5}
    rows = rows_from_runs({**runs, "bottle": {**runs["bottle"], "mrac": broken}})
    by_name = {r.figure: r for r in rows}
    assert isinstance(rows[0], Row)
    assert not by_name["Fig. 17: MRAC slip rate after the first impact"].ok
    assert by_name["Fig. 16: no control"].ok
    # And a Table 3 MRAC that tracks no better than none fails its row.
    lazy = copy.copy(runs["table3"]["mrac"])
    lazy.metrics = {
        **lazy.metrics,
        "tracking_rmse_mm": runs["table3"]["none"].metrics["tracking_rmse_mm"],
    }
    rows = rows_from_runs({**runs, "table3": {**runs["table3"], "mrac": lazy}})
    assert not {r.figure: r for r in rows}["Fig. 13: x tracks x_m"].ok


def test_robustness_is_not_met_when_the_compensation_does_as_well(
    runs: Runs, study: Robustness
) -> None:
    case = next(iter(study))
    tie = {case: {"mrac": study[case]["mrac"], "slip": study[case]["mrac"]}}
    assert not {r.figure: r for r in rows_from_runs(runs, tie)}[ROBUST].ok
    assert {r.figure: r for r in rows_from_runs(runs, study)}[ROBUST].ok
    # Fig. 8's error row reads the compensation's own figure.
    slip = copy.copy(runs["bottle"]["slip"])
    slip.metrics = {**slip.metrics, "feedback_step_error_max_v": 0.06}
    rows = rows_from_runs({**runs, "bottle": {**runs["bottle"], "slip": slip}})
    assert not {r.figure: r for r in rows}[
        "Fig. 8a: its error (successive readings' difference)"
    ].ok
