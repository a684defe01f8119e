"""The evaluate stage on a tiny run: metrics against labels and truth, baselines, report."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from pipeline import evaluate, train
from pipeline.config import compose
from pipeline.evaluate.metrics import label_error, regression_metrics
from pipeline.runs import RunError, sha256_file
from tests.helpers.settings import TINY

FAST_EVAL = [
    "evaluate.thesis_epochs=10",
    "evaluate.gp_max_rows=120",
    "evaluate.mlp_max_rows=200",
    "evaluate.mlp_alphas=[0.01,1.0]",
    "evaluate.mlp_cv_folds=2",
    "evaluate.n_jobs=1",
]


@pytest.fixture(scope="module")
def evaluated(twin_processed, tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    paths = [f"paths.processed={twin_processed}", f"paths.outputs={root / 'out'}",
             f"paths.reports={root / 'rep'}", "run=e"]  # fmt: skip
    train.run(compose([*paths, *TINY]))
    metrics = evaluate.run(compose([*paths, *TINY, *FAST_EVAL]))
    return root, paths, metrics


def test_report_has_every_method_protocol_and_the_thesis_figures(evaluated):
    root, _, metrics = evaluated
    rep = root / "rep" / "e"
    on_disk = json.loads((rep / "metrics.json").read_text())
    assert on_disk["run"] == "e"
    # Which run.json it evaluated: export quotes it only on a version of that very run.
    assert on_disk["run_json_sha256"] == sha256_file(root / "out" / "e" / "run.json")
    total = on_disk["methods"]["model"]["theta_total_deg"]
    assert set(total) == {"random", "loso"}
    assert set(total["loso"]["per_fold"]) == {"loso-twin-s1", "loso-twin-s2", "loso-twin-s3"}
    for ref in ("labels", "truth"):
        m = total["loso"][ref]
        assert m["n"] > 1000 and 0 < m["rmse"] < 30 and 0.9 < m["r"] <= 1
        assert 0 <= m["coverage_68"] <= m["coverage_95"] <= 1
    # Every baseline ran on total angle; kinematics has no force; the thesis recipe only total.
    methods = on_disk["methods"]
    assert set(methods) == {"model", "thesis", "linear", "kinematics", "gp", "mlp"}
    assert "force_n" not in methods["kinematics"] and "force_n" not in methods["thesis"]
    assert "force_n" in methods["gp"]
    assert max(on_disk["baseline_notes"]["gp"]["rows_used"].values()) == 120
    # Each target's baseline inputs are recorded: the model's own for that target (here the
    # force model keeps fibercal's per-target inputs, the loads included, the angle does not).
    run_info = json.loads((root / "out" / "e" / "run.json").read_text())
    used = on_disk["baseline_notes"]["linear"]["features"]
    assert used == run_info["target_features"]
    assert used["force_n"] != used["theta_total_deg"]
    sp = on_disk["thesis_protocols"]
    assert set(sp) == {"one_session", "three_sessions", "unseen_session"}
    assert set(sp["one_session"]["per"]) == {"twin-s1", "twin-s2", "twin-s3"}
    assert sp["unseen_session"]["thesis_rmse"] == 5.69
    text = (rep / "report.md").read_text()
    for figure in ("1.17", "2.36", "5.69", "Camera labels against the truth", "subsamples"):
        assert figure in text
    # The one-session figure is said to follow the labels' error, with this run's own.
    label_rms = on_disk["label_error"]["theta_total_deg"]["rmse"]
    assert f"this run's camera labels err {label_rms:.2f} deg RMS on the total" in text
    for png in on_disk["figures"]:
        assert (rep / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {
        "regression.png",
        "estimate_vs_time.png",
        "intensity_loss.png",
        "force_vs_intensity.png",
        "loading_loops.png",
    } <= set(on_disk["figures"])
    assert metrics["checks"]["coverage_95"]["band"] == [0.90, 0.98]


def test_figures_match_the_predictions_on_disk(evaluated):
    root, _, metrics = evaluated
    pred = pd.read_parquet(root / "out" / "e" / "folds" / "random" / "predictions.parquet")
    err = pred["pred_theta_total_deg"] - pred["true_theta_total_deg"]
    rmse = float(np.sqrt(np.mean(err**2)))
    got = metrics["methods"]["model"]["theta_total_deg"]["random"]["truth"]["rmse"]
    assert got == pytest.approx(rmse, rel=1e-10)  # pandas and numpy reduce in other orders
    ok = pred["label_ok"].to_numpy()
    lab = pred["pred_theta_total_deg"][ok] - pred["theta_total_deg"][ok]
    got = metrics["methods"]["model"]["theta_total_deg"]["random"]["labels"]
    assert got["n"] == int(ok.sum())
    assert got["rmse"] == pytest.approx(float(np.sqrt(np.mean(lab**2))), rel=1e-10)


def test_a_changed_training_file_is_refused_and_nothing_written(
    evaluated, twin_processed, tmp_path
):
    root, _, _ = evaluated
    data = tmp_path / "data"
    shutil.copytree(twin_processed, data)
    run_dir = tmp_path / "out" / "e"
    shutil.copytree(root / "out" / "e", run_dir)
    info = json.loads((run_dir / "run.json").read_text())
    info["training_files"] = {
        str(data / p.split("/")[-1]): h for p, h in info["training_files"].items()
    }
    (run_dir / "run.json").write_text(json.dumps(info))
    df = pd.read_parquet(data / "twin-s1.parquet")
    df.loc[0, "flexor_mm"] += 1.0
    df.to_parquet(data / "twin-s1.parquet", index=False)
    cfg = compose([f"paths.outputs={tmp_path / 'out'}", f"paths.reports={tmp_path / 'rep'}",
                   "run=e", *FAST_EVAL])  # fmt: skip
    with pytest.raises(RunError, match=r"twin-s1.parquet: changed since run e"):
        evaluate.run(cfg)
    assert not (tmp_path / "rep").exists()


def test_a_second_evaluation_reads_every_baseline_from_the_cache(evaluated):
    _, paths, first = evaluated
    again = evaluate.run(compose([*paths, *TINY, *FAST_EVAL, "overwrite=true"]))
    for note in again["baseline_notes"].values():
        assert note["cached"] == note["fits"] > 0
    for method in ("thesis", "gp", "mlp"):
        a = first["methods"][method]["theta_total_deg"]["loso"]["truth"]
        b = again["methods"][method]["theta_total_deg"]["loso"]["truth"]
        assert a == b
    assert again["thesis_protocols"] == first["thesis_protocols"]


def test_a_damaged_cache_entry_is_refitted_with_a_warning(evaluated, caplog):
    # After the test above, which reads the cache as evaluated left it.
    _, paths, first = evaluated
    entries = sorted((evaluated[0] / "out" / ".baseline-cache").glob("*.npz"))
    cut, junk = entries[0], entries[1]
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])  # a write that was cut short
    junk.write_bytes(b"not a zip file at all")
    with caplog.at_level("WARNING", logger="pipeline.evaluate"):
        again = evaluate.run(compose([*paths, *TINY, *FAST_EVAL, "overwrite=true"]))
    warned = [r.getMessage() for r in caplog.records if "damaged baseline-cache" in r.message]
    assert len(warned) == 2 and {str(cut), str(junk)} == {w.split(": ")[0] for w in warned}
    notes = again["baseline_notes"].values()
    assert sum(n["fits"] - n["cached"] for n in notes) == 2  # those two refitted, no other
    for entry in (cut, junk):  # and written whole again
        with np.load(entry) as z:
            assert z["mean"].size > 0
    assert again["methods"] == first["methods"]  # the same fits, the same figures


def test_regression_metrics_and_coverage_of_a_calibrated_normal():
    rng = np.random.default_rng(3)
    y = rng.uniform(0, 100, 20000)
    sd = rng.uniform(0.5, 2.0, y.size)
    est = y + sd * rng.standard_normal(y.size)
    m = regression_metrics(y, est, sd)
    assert m["coverage_68"] == pytest.approx(0.6827, abs=0.01)
    assert m["coverage_95"] == pytest.approx(0.9545, abs=0.005)
    assert m["rmse"] == pytest.approx(np.sqrt(np.mean(sd**2)), rel=0.02)
    # Half the std: the intervals are too narrow and coverage falls accordingly.
    # 1.96 * sd / 2 = 0.98 sd: P(|z| < 0.98) = 0.673.
    assert regression_metrics(y, est, sd / 2)["coverage_95"] == pytest.approx(0.673, abs=0.01)
    nan = regression_metrics(np.array([np.nan]), np.array([1.0]))
    assert nan["n"] == 0 and np.isnan(nan["rmse"])


def test_label_error_uses_labelled_rows_only():
    df = pd.DataFrame(
        {"theta_total_deg": [1.0, 2.0, np.nan], "true_theta_total_deg": [0.0, 2.0, 5.0],
         "label_ok": [True, True, False]}
    )  # fmt: skip
    e = label_error(df, ["theta_total_deg", "force_n"])
    assert list(e) == ["theta_total_deg"]
    assert e["theta_total_deg"]["n"] == 2
    assert e["theta_total_deg"]["rmse"] == pytest.approx(np.sqrt(0.5))
    assert e["theta_total_deg"]["median_abs_error"] == pytest.approx(0.5)
