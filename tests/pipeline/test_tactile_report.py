"""make tactile-report: reports/tactile/metrics.json exactly as specified."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.config import ConfigError, compose
from pipeline.tactile.report import load_test, run


def test_metrics_json_has_exactly_the_specified_keys(tmp_path: Path) -> None:
    result = run(compose([f"paths.reports={tmp_path}"]))
    out = Path(result["out_dir"])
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
    assert text.count("| dragon_skin_10 |") == 9 and text.count("| mold_star_20t |") == 9


def test_a_bad_test_file_names_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "stickslip.yaml"
    bad.write_text("stage_speed_mm_s: 1.0\n")
    with pytest.raises(ConfigError, match=r"stickslip\.yaml: rest_s: missing"):
        load_test(bad)
