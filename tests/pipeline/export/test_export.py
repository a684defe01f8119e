"""make export: artifacts from a real training run, versions, atomic writes, ONNX and parity."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import rig
from pipeline import export
from pipeline.config import compose
from pipeline.dataset import read_sessions
from pipeline.export.onnx import onnx_predict
from pipeline.runs import RunError, read_run, sha256_file
from rig.estimator import LiveEstimator
from rig.estimator.artifact import CARD, MODEL_JSON, ONNX, list_versions, load_artifact
from rig.estimator.mlp import mlp_predict_numpy
from tests.helpers.run_fixture import THESIS_FEATURES, RunFixture, make_run

ROOT = Path(__file__).resolve().parents[3]
TARGETS = ("theta_total_deg", "force_n")


@pytest.fixture(scope="module")
def base_run(tmp_path_factory: pytest.TempPathFactory) -> RunFixture:
    return make_run(tmp_path_factory.mktemp("export_base"), targets=TARGETS, epochs=30)


@pytest.fixture
def fx(base_run: RunFixture, tmp_path: Path) -> RunFixture:
    """A private copy of the run (its models folder starts empty)."""
    shutil.copytree(base_run.root, tmp_path, dirs_exist_ok=True)
    return _moved(base_run, tmp_path)


def _moved(fx: RunFixture, root: Path) -> RunFixture:
    return fx.moved(root)


def _export(fx: RunFixture, *extra: str) -> dict:
    return export.run(compose([*fx.overrides(), *extra]))


def test_export_writes_a_complete_artifact_per_target(fx: RunFixture) -> None:
    summary = _export(fx)
    assert [m["target"] for m in summary["models"]] == list(TARGETS)
    info = read_run(fx.run_dir)
    evaluation = json.loads((fx.reports_dir / fx.run / "metrics.json").read_text())
    for m in summary["models"]:
        assert m["version"] == "v1" and not m["reused"]
        art = load_artifact(m["path"])
        meta = art.meta
        record = json.loads((fx.run_dir / "folds" / "deploy" / f"{art.target}.json").read_text())
        assert art.inputs == THESIS_FEATURES
        assert art.train_min.tolist() == record["x_min"]
        assert art.train_max.tolist() == record["x_max"]
        assert meta["training"]["training_files"] == info["training_files"]
        assert meta["software_version"] == rig.__version__ and meta["schema_version"] == 1
        assert meta["config"] == info["config"]
        assert meta["metrics"]["evaluation"] == evaluation
        assert meta["front_end"]["motor"] == info["config"]["rig"]["motor"]
        assert meta["validity"]["range_margin_fraction"] == 0.05
        assert meta["output"]["unit"] == {"theta_total_deg": "deg", "force_n": "N"}[art.target]
    card = (fx.models_dir / "theta_total_deg" / "v1" / CARD).read_text()
    rmse = evaluation["methods"]["model"]["theta_total_deg"]["loso"]["labels"]["rmse"]
    assert "total bending angle" in card and "s1, s2" in card
    assert f"| unseen session: RMSE vs labels | {rmse:.4g} |" in card
    assert "digital twin" in card and "Limits" in card


def test_onnx_agrees_with_numpy(fx: RunFixture) -> None:
    for m in _export(fx)["models"]:
        art = load_artifact(m["path"])
        rng = np.random.default_rng(5)
        span = art.train_max - art.train_min
        x = rng.uniform(art.train_min - 0.3 * span, art.train_max + 0.3 * span, (200, 3))
        mean, std = mlp_predict_numpy(x, art.params, return_std=True)
        o_mean, o_std = onnx_predict(Path(m["path"]) / ONNX, x)
        np.testing.assert_allclose(o_mean, mean, rtol=0, atol=1e-9)
        np.testing.assert_allclose(o_std, std, rtol=0, atol=1e-9)


def test_onnx_of_a_linear_model_agrees(tmp_path: Path) -> None:
    fx = make_run(tmp_path, hidden_units=0, epochs=20)
    path = Path(_export(fx)["models"][0]["path"])
    art = load_artifact(path)
    x = np.random.default_rng(1).uniform(art.train_min, art.train_max, (50, 3))
    mean, std = mlp_predict_numpy(x, art.params, return_std=True)
    o_mean, o_std = onnx_predict(path / ONNX, x)
    np.testing.assert_allclose(o_mean, mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(o_std, std, rtol=0, atol=1e-9)


def test_the_estimator_reproduces_the_folds_predictions(fx: RunFixture) -> None:
    _export(fx)
    processed = read_sessions(fx.processed_dir)
    pred = pd.read_parquet(fx.run_dir / "folds" / "deploy" / "predictions.parquet")
    rows = pred[["session", "frame"] + [f"{k}_{t}" for t in TARGETS for k in ("pred", "std")]]
    joined = processed.merge(rows, on=["session", "frame"], validate="one_to_one")
    assert len(joined) == len(pred) > 100
    for target in TARGETS:
        est = LiveEstimator.load(fx.models_dir / target / "latest")
        res = est.estimate(*(joined[c].to_numpy() for c in THESIS_FEATURES))
        assert res.valid.all()
        np.testing.assert_allclose(res.value, joined[f"pred_{target}"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.std, joined[f"std_{target}"], rtol=0, atol=1e-9)
        for i in range(0, len(joined), 37):  # the scalar path too
            one = est.estimate(*(float(joined[c].iloc[i]) for c in THESIS_FEATURES))
            assert abs(one.value - joined[f"pred_{target}"].iloc[i]) < 1e-9
            assert abs(one.std - joined[f"std_{target}"].iloc[i]) < 1e-9


def test_versions_increase_and_same_files_reuse(fx: RunFixture) -> None:
    target_dir = fx.models_dir / "theta_total_deg"
    assert _export(fx)["models"][0]["version"] == "v1"
    again = _export(fx)["models"][0]
    assert again["version"] == "v1" and again["reused"]
    assert _export(fx, "export.force=true")["models"][0]["version"] == "v2"
    assert load_artifact(target_dir / "latest").version == "v2"
    # The newest is deleted: latest falls back to v1, and v2 is never issued again.
    shutil.rmtree(target_dir / "v2")
    assert load_artifact(target_dir / "latest").version == "v1"
    assert _export(fx, "export.force=true")["models"][0]["version"] == "v3"
    assert [n for n, _ in list_versions(target_dir)] == [1, 3]
    issued = json.loads((target_dir / export.REGISTRY).read_text())["issued"]
    assert [e["version"] for e in issued] == ["v1", "v2", "v3"]
    # New evaluation metrics are a new source: a new version without force.
    metrics = fx.reports_dir / fx.run / "metrics.json"
    data = json.loads(metrics.read_text())
    metrics.write_text(json.dumps({**data, "new_session": {}}))
    assert _export(fx, "export.targets=[theta_total_deg]")["models"][0]["version"] == "v4"


def test_a_damaged_newest_version_is_not_reused(fx: RunFixture) -> None:
    target_dir = fx.models_dir / "theta_total_deg"
    assert _export(fx, "export.targets=[theta_total_deg]")["models"][0]["version"] == "v1"
    cfg = compose([*fx.overrides(), "export.targets=[theta_total_deg]"])
    assert not export.needs_run(cfg)
    card = target_dir / "v1" / "card.md"
    card.write_text(card.read_text() + "tampered\n")
    assert export.needs_run(cfg)  # what make all asks: the same rule as the reuse below
    out = _export(fx, "export.targets=[theta_total_deg]")
    m = out["models"][0]
    # The same sources, but v1 fails the rig's check: a new version, and the summary says why.
    assert m["version"] == "v2" and not m["reused"]
    assert m["replaced_damaged"].startswith("v1 refused (") and "card.md" in m["replaced_damaged"]
    assert "v1 refused" in export.format_summary(out)
    assert load_artifact(target_dir / "latest").version == "v2"
    assert card.read_text().endswith("tampered\n")  # the damaged version is left for a look


def test_a_crash_while_writing_leaves_no_version(
    fx: RunFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    _export(fx)
    target_dir = fx.models_dir / "theta_total_deg"

    def crash(*args, **kwargs):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(export, "write_onnx", crash)
    with pytest.raises(OSError, match="simulated"):
        _export(fx, "export.force=true")
    assert [p.name for p in target_dir.iterdir() if p.is_dir()] == ["v1"]  # no v2, no temp
    # An export killed outright leaves its temporary folder: ignored, then cleared.
    (target_dir / ".tmp-v2-killed").mkdir()
    (target_dir / ".tmp-v2-killed" / MODEL_JSON).write_text("{")
    assert load_artifact(target_dir / "latest").version == "v1"
    monkeypatch.undo()
    assert _export(fx, "export.force=true")["models"][0]["version"] == "v2"
    assert not list(target_dir.glob(".tmp-*"))


def test_the_newest_run_is_exported_unless_one_is_named(tmp_path: Path) -> None:
    old = make_run(tmp_path, run="old", epochs=10, created="2026-01-01T00:00:00+00:00")
    make_run(tmp_path, run="new", epochs=10, created="2026-02-01T00:00:00+00:00")
    assert export.find_run(old.outputs_dir, None).name == "new"
    assert _export(old)["run"] == "new"
    summary = _export(old, "export.run=old", "export.force=true")
    assert summary["run"] == "old" and summary["models"][0]["version"] == "v2"
    assert load_artifact(summary["models"][0]["path"]).meta["training"]["run"] == "old"


def test_bad_requests_name_the_file(fx: RunFixture, tmp_path: Path) -> None:
    with pytest.raises(RunError, match="no training runs"):
        export.run(compose([f"paths.outputs={tmp_path / 'nothing'}"]))
    with pytest.raises(RunError, match="no training run there"):
        _export(fx, "export.run=missing")
    with pytest.raises(RunError, match=r"export.targets \['theta_pip_deg'\] were not trained"):
        _export(fx, "export.targets=[theta_pip_deg]")
    with pytest.raises(RunError, match=r"theta_total_deg\.npz: no trained network .* 'random'"):
        _export(fx, "export.fold=random")


def test_without_evaluation_the_card_says_so(fx: RunFixture) -> None:
    (fx.reports_dir / fx.run / "metrics.json").unlink()
    art = load_artifact(_export(fx)["models"][0]["path"])
    assert art.meta["metrics"]["evaluation"] is None
    assert "**Not evaluated**: no evaluation of the run" in (art.path / CARD).read_text()


def test_a_retrained_run_is_not_quoted_its_earlier_evaluation(tmp_path: Path) -> None:
    fx = make_run(tmp_path, epochs=10, sessions=("s1", "s2"))
    first = load_artifact(_export(fx)["models"][0]["path"])
    assert first.meta["metrics"]["evaluation"]["run_json_sha256"] == sha256_file(
        fx.run_dir / "run.json"
    )
    # Trained again under the same name on three sessions; the report is still the old one's.
    metrics = (fx.reports_dir / fx.run / "metrics.json").read_bytes()
    make_run(tmp_path, epochs=10, sessions=("s1", "s2", "s3"), created="2026-02-01T00:00:00+00:00")
    (fx.reports_dir / fx.run / "metrics.json").write_bytes(metrics)
    again = load_artifact(_export(fx)["models"][0]["path"])
    assert again.version == "v2" and again.meta["training"]["sessions"] == ["s1", "s2", "s3"]
    assert again.meta["metrics"]["evaluation"] is None
    assert "trained again" in again.meta["metrics"]["not_evaluated"]
    card = (again.path / CARD).read_text()
    assert "**Not evaluated**" in card and "unseen session: RMSE" not in card
    # An evaluation of another run of that name is not quoted either.
    other = json.loads(metrics)
    other["run"] = "someone-else"
    (fx.reports_dir / fx.run / "metrics.json").write_text(json.dumps(other))
    third = load_artifact(_export(fx)["models"][0]["path"])
    assert "of run 'someone-else'" in third.meta["metrics"]["not_evaluated"]


def test_extra_inputs_are_exported_with_their_units(tmp_path: Path) -> None:
    fx = make_run(tmp_path, features=(*THESIS_FEATURES, "photodiode_v"), epochs=10)
    art = load_artifact(_export(fx)["models"][0]["path"])
    assert art.inputs[-1] == "photodiode_v" and art.units[-1] == "V"


def test_make_export_command_line(fx: RunFixture) -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline.export",
            *fx.overrides(),
            f"hydra.run.dir={fx.root / 'hydra'}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert "theta_total_deg    v1" in out.stdout and "(written)" in out.stdout
