"""The grasping report: the thesis's Fig. 13 and Figs. 16-17 reproduced on the twin, and the three
controllers side by side in ``metrics.json``."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import pytest

from pipeline.config import compose
from pipeline.grasp_report import Row, Runs, rows_from_runs, run, run_all
from rig.config import load_rig_config


@pytest.fixture(scope="module")
def runs() -> Runs:
    """Every scenario under every controller on the default twin, seed 0, once."""
    return run_all(load_rig_config("twin"), seed=0)


def test_report_runs_every_grasp_config_and_every_claim_holds(tmp_path: Path, runs: Runs) -> None:
    # The composed default config is the same twin and seed as the fixture's runs.
    cfg = compose([f"paths.reports={tmp_path}"])
    assert cfg.rig.seed == 0 and cfg.rig.kind == "twin"
    result = run(cfg, runs)
    out = tmp_path / "grasp"
    assert Path(result["out_dir"]) == out
    for name in ("fig13_table3.png", "fig16_17_bottle.png", "grasp_report.md", "metrics.json"):
        assert (out / name).stat().st_size > 1000 or name.endswith((".md", ".json"))
    claims = {k: v for k, v in result.items() if k != "out_dir"}
    assert len(claims) == 7 and all(claims.values()), claims
    text = (out / "grasp_report.md").read_text()
    assert text.count("| yes |") == 7 and "| NO |" not in text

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
