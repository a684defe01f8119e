"""make models: the listing, one version in detail, two side by side, damaged ones flagged."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline import artifacts, export
from pipeline.config import compose
from tests.pipeline.run_fixture import RunFixture, make_run


@pytest.fixture(scope="module")
def fx(tmp_path_factory: pytest.TempPathFactory) -> RunFixture:
    """v1 from run-a; v2 from run-b, trained with more hidden units on the same sessions."""
    root = tmp_path_factory.mktemp("models")
    a = make_run(root, run="run-a", epochs=10, created="2026-01-01T00:00:00+00:00")
    export.run(compose(a.overrides()))
    b = make_run(root, run="run-b", hidden_units=5, epochs=10, created="2026-01-02T00:00:00+00:00")
    metrics = b.reports_dir / "run-b" / "metrics.json"
    data = json.loads(metrics.read_text())
    data["targets"]["theta_total_deg"]["loso"]["rmse"] = 4.25
    metrics.write_text(json.dumps(data))
    export.run(compose(b.overrides()))
    return b


def test_list_shows_every_version_with_headline_figures(fx: RunFixture) -> None:
    rows = artifacts.list_models(fx.models_dir)
    assert [(r["target"], r["version"], r["status"]) for r in rows] == [
        ("theta_total_deg", "v1", "ok"),
        ("theta_total_deg", "v2", "ok"),
    ]
    assert rows[1]["run"] == "run-b" and dict(rows[1]["headline"])["loso/rmse"] == 4.25
    text = artifacts.format_list(rows, fx.models_dir)
    assert "loso/rmse 4.25" in text and "run run-a" in text


def test_show_one_version(fx: RunFixture) -> None:
    text = artifacts.show_model(artifacts.resolve_ref(fx.models_dir, "theta_total_deg"))
    assert text.startswith("theta_total_deg v2") and "verified" in text
    assert "flexor_mm" in text and "trained on" in text and "loso/rmse" in text
    assert "5 hidden tanh units" in text and "run run-b" in text


def test_compare_shows_metrics_side_by_side_and_the_config_diff(fx: RunFixture) -> None:
    a = artifacts.resolve_ref(fx.models_dir, "theta_total_deg/v1")
    b = artifacts.resolve_ref(fx.models_dir, "v2", like=a)
    text = artifacts.compare_models(a, b)
    assert "theta_total_deg/v1" in text and "theta_total_deg/v2" in text
    loso = next(line for line in text.splitlines() if "loso/rmse" in line)
    assert loso.split()[-1] == "4.25"
    assert "model.hidden_units: 4 -> 5" in text
    assert "training files: identical" in text


def test_a_damaged_version_is_listed_as_refused(fx: RunFixture, tmp_path: Path) -> None:
    import shutil

    dst = tmp_path / "models"
    shutil.copytree(fx.models_dir, dst)
    card = dst / "theta_total_deg" / "v1" / "card.md"
    card.write_text(card.read_text() + "edited\n")
    rows = artifacts.list_models(dst)
    assert rows[0]["status"].startswith("REFUSED") and "card.md" in rows[0]["status"]
    assert rows[1]["status"] == "ok"
    assert artifacts.main(["--models-dir", str(dst), "show", "theta_total_deg/v1"]) == 1


def test_make_models_command_line(fx: RunFixture, capsys: pytest.CaptureFixture[str]) -> None:
    def cli(*args: str) -> str:
        assert artifacts.main(["--models-dir", str(fx.models_dir), *args]) == 0
        return capsys.readouterr().out

    assert "theta_total_deg" in cli() and "v2" in cli("list")
    assert "config diff" in cli("compare", "theta_total_deg/v1", "v2")
    assert cli("show", "theta_total_deg/latest").startswith("theta_total_deg v2")


def test_headline_figures_are_found_whatever_the_nesting() -> None:
    from pipeline.export.model_card import headline_metrics

    records = {
        "rows": [
            {"target": "theta_total_deg", "split": "random", "rmse_deg": 1.2, "n_test": 90},
            {"target": "force_n", "split": "random", "rmse_n": 0.3},
            {"target": "theta_total_deg", "split": "loso", "max_error_deg": 9.5, "r": 0.98},
        ],
        "label_noise": {"theta_total_deg": {"std_rmse": 0.1}},
    }
    assert headline_metrics(records, "theta_total_deg") == [
        ("rows/random/rmse_deg", 1.2),
        ("rows/loso/max_error_deg", 9.5),
        ("rows/loso/r", 0.98),
    ]
    assert headline_metrics({"status": "ok", "nan": {"rmse": float("nan")}}, "force_n") == []
