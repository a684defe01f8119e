"""The grasping report: the seed's Fig. 13 and Figs. 16-17 reproduced on the twin."""

from __future__ import annotations

import copy
from pathlib import Path

from pipeline.config import compose
from pipeline.grasp_report import Row, rows_from_runs, run


def test_report_runs_every_grasp_config_and_every_claim_holds(tmp_path: Path) -> None:
    cfg = compose([f"paths.reports={tmp_path}"])
    result = run(cfg)
    out = tmp_path / "grasp"
    assert Path(result["out_dir"]) == out
    for name in ("fig13_table3.png", "fig16_17_bottle.png", "grasp_report.md"):
        assert (out / name).stat().st_size > 1000 or name.endswith(".md")
    claims = {k: v for k, v in result.items() if k != "out_dir"}
    assert len(claims) == 5 and all(claims.values()), claims
    text = (out / "grasp_report.md").read_text()
    assert text.count("| yes |") == 5 and "| NO |" not in text


def test_a_missed_figure_is_reported_as_such(tmp_path: Path) -> None:
    # The table must be able to say NO: feed it the real runs with the MRAC figure broken.
    from pipeline.grasp_report import run_all
    from rig.config import load_rig_config

    runs = run_all(load_rig_config("sim"), seed=0)
    broken = copy.copy(runs["grasp_mrac"])
    broken.metrics = {**broken.metrics, "max_abs_slip_rate_after_impact_mm_s": 0.5}
    rows = rows_from_runs({**runs, "grasp_mrac": broken})
    by_name = {r.figure: r for r in rows}
    assert isinstance(rows[0], Row)
    assert not by_name["Fig. 17: MRAC slip rate after the first impact"].ok
    assert by_name["Fig. 16: no control"].ok
