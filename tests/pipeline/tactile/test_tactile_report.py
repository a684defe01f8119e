"""make tactile-report: reports/tactile/metrics.json exactly as specified."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.config import ConfigError, compose
from pipeline.tactile.report import format_summary, load_test, run

#: A two-point threshold grid: the held-out machinery runs whole, the search stays cheap.
SMALL_GRID = [
    "tactile.stickslip.threshold_grid.slope_window_s=[0.1]",
    "tactile.stickslip.threshold_grid.pre_slip_fraction=[0.6,0.75]",
    "tactile.stickslip.threshold_grid.slip_rise_fraction=[0.02]",
    "tactile.stickslip.threshold_grid.slip_exit_fraction=[0.3]",
    "tactile.stickslip.threshold_grid.floor_per_s=[0.02]",
]


def test_metrics_json_has_exactly_the_specified_keys(tmp_path: Path) -> None:
    result = run(compose([f"paths.reports={tmp_path}", *SMALL_GRID]))
    out = Path(result["out_dir"])
    said = format_summary(result).splitlines()
    assert [line.split(":")[0] for line in said[:2]] == ["classifier", "baseline"]
    assert len(said) == 2 + len(result["held_out"]) + 1 and said[-1].startswith(f"wrote {out}/")
    doc = json.loads((out / "metrics.json").read_text())
    keys = {"phases", "latency_ms", "false_alarms_per_min"}
    assert set(doc) == keys | {"baseline"}
    assert set(doc["baseline"]) == keys
    for block in (doc, doc["baseline"]):
        assert set(block["phases"]) == {"stick", "pre_slip", "slip"}
        for pr in block["phases"].values():
            assert set(pr) == {"precision", "recall"}
            assert 0.0 <= pr["precision"] <= 1.0 and 0.0 <= pr["recall"] <= 1.0
        assert block["false_alarms_per_min"] >= 0.0
    # Over all 18 cases the classifier finds slips sooner and more often than the baseline,
    # and finds pre-slip, which the baseline cannot.
    assert doc["latency_ms"] < doc["baseline"]["latency_ms"]
    assert doc["phases"]["slip"]["recall"] > doc["baseline"]["phases"]["slip"]["recall"]
    assert (
        doc["phases"]["pre_slip"]["recall"] > 0.3 > doc["baseline"]["phases"]["pre_slip"]["recall"]
    )
    text = (out / "tactile_report.md").read_text()
    case_rows = [
        line
        for line in text.splitlines()
        if line.startswith(("| dragon_skin_10 |", "| mold_star_20t |"))
    ]
    assert len(case_rows) == 18
    # Fig. 6: every case breaks away once and its normal force reaches 0.
    assert all(row.split(" | ")[4] == "1" and row.endswith("| 0.000 |") for row in case_rows)

    # Held out: three schemes, every case held out once in each, judged against 0.85.
    held = json.loads((out / "heldout.json").read_text())
    assert held["goal"] == 0.85 and held["grid_points"] == 2
    samples = sum(sum(map(int, r.split(" | ")[3].split(" / "))) for r in case_rows)
    folds = {"material": 2, "indenter": 3, "initial force": 3}
    for scheme, n_folds in folds.items():
        block = held["schemes"][scheme]
        assert len(block["folds"]) == n_folds
        assert sum(map(sum, block["confusion"]["samples"])) == samples
        values = [v for pr in block["pooled"].values() for v in pr.values()]
        assert block["met"] == (min(values) >= 0.85)
        line = next(x for x in text.splitlines() if x.startswith(f"| one {scheme} |"))
        assert line.endswith("| met |" if block["met"] else "| NOT met |")
    assert (out / "phase_features.png").stat().st_size > 1000


def test_a_bad_test_file_names_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "stickslip.yaml"
    bad.write_text("stage_speed_mm_s: 1.0\n")
    with pytest.raises(ConfigError, match=r"stickslip\.yaml: rest_s: missing"):
        load_test(bad)
