"""The train stage: run format, seeding, label exclusion, bad input, and a Hydra sweep."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import train
from pipeline.config import compose
from pipeline.dataset import DatasetError
from pipeline.folds import TrainingDataError
from pipeline.runs import fold_dir, load_model, read_run
from rig.estimator.mlp import mlp_predict_numpy
from rig.estimator.session_calibration import SessionPrior
from tests.helpers.settings import TINY

pytestmark = pytest.mark.numerics

ROOT = Path(__file__).resolve().parents[3]


def _cfg(processed: Path, outputs: Path, *extra: str):
    return compose([f"paths.processed={processed}", f"paths.outputs={outputs}", *TINY, *extra])


def test_run_has_the_runs_format_and_the_numpy_predictor_reproduces_it(twin_processed, tmp_path):
    summary = train.run(_cfg(twin_processed, tmp_path, "run=t"))
    run_dir = tmp_path / "t"
    info = read_run(run_dir)
    names = [f["name"] for f in info["folds"]]
    assert names == ["random", "loso-twin-s1", "loso-twin-s2", "loso-twin-s3", "deploy"]
    assert info["targets"] == ["theta_total_deg", "force_n"]
    assert set(info["training_files"]) == {str(p) for p in sorted(twin_processed.glob("*.parquet"))}
    assert not list(tmp_path.glob("t.tmp-*"))
    df = pd.concat([pd.read_parquet(p) for p in sorted(twin_processed.glob("*.parquet"))])
    n_missing = int((~df["label_ok"]).sum())
    # The deploy fold trains on every row except the unlabelled ones (angles) and strides by 2.
    _, rec = load_model(fold_dir(run_dir, "deploy"), "theta_total_deg")
    assert rec["n_excluded_label"] == n_missing > 0
    assert rec["n_train"] == len(range(0, len(df) - n_missing, 2))
    _, rec_f = load_model(fold_dir(run_dir, "deploy"), "force_n")
    assert rec_f["n_excluded_label"] == 0 and rec_f["n_train"] == len(range(0, len(df), 2))
    assert summary["excluded_label"]["deploy/theta_total_deg"] == n_missing
    # The held-out session's predictions are what the saved parameters give in numpy alone.
    pred = pd.read_parquet(fold_dir(run_dir, "loso-twin-s2") / "predictions.parquet")
    assert set(pred["session"]) == {"twin-s2"}
    params, rec = load_model(fold_dir(run_dir, "loso-twin-s2"), "theta_total_deg")
    mean, std = mlp_predict_numpy(pred[rec["features"]].to_numpy(), params, return_std=True)
    np.testing.assert_allclose(mean, pred["pred_theta_total_deg"], rtol=1e-9, atol=1e-9)
    # The unseen session's std adds the session curve's prior predictive, sized on the other
    # LOSO folds (the sessions have the routine); the constant shift stays recorded.
    assert rec["session_shift_std"] > 0.0
    interval = SessionPrior.from_json(rec["session_calibration"]).predictive()
    assert interval is not None
    want = interval.apply(mean, std, pred["direction"].to_numpy())[1]
    np.testing.assert_allclose(want, pred["std_theta_total_deg"], rtol=1e-9, atol=1e-9)
    assert np.all(want > std)
    _, deploy_rec = load_model(fold_dir(run_dir, "deploy"), "theta_total_deg")
    assert deploy_rec["session_shift_std"] > 0.0 and "session_calibration" in deploy_rec
    _, random_rec = load_model(fold_dir(run_dir, "random"), "theta_total_deg")
    assert "session_shift_std" not in random_rec  # tested on its own sessions: no shift
    rows = pd.read_parquet(fold_dir(run_dir, "loso-twin-s2") / "train_rows.parquet")
    assert "twin-s2" not in set(rows["session"])


def test_same_config_gives_the_same_numbers_and_an_existing_run_is_kept(twin_processed, tmp_path):
    cfg = _cfg(twin_processed, tmp_path, "run=a", "split=random")
    train.run(cfg)
    first = pd.read_parquet(fold_dir(tmp_path / "a", "random") / "predictions.parquet")
    with pytest.raises(FileExistsError, match="overwrite=true"):
        train.run(cfg)
    train.run(_cfg(twin_processed, tmp_path, "run=a", "split=random", "overwrite=true"))
    again = pd.read_parquet(fold_dir(tmp_path / "a", "random") / "predictions.parquet")
    # The same computation twice in one process: bit for bit.
    np.testing.assert_array_equal(first["pred_force_n"], again["pred_force_n"])
    assert [f["name"] for f in read_run(tmp_path / "a")["folds"]] == ["random", "deploy"]


def _broken_copy(src: Path, dst: Path, edit) -> Path:
    dst.mkdir()
    for p in src.glob("*.parquet"):
        shutil.copy(p, dst / p.name)
    path = dst / "twin-s2.parquet"
    df = pd.read_parquet(path)
    edit(df)
    df.to_parquet(path, index=False)
    return dst


def _nan_flexor(df: pd.DataFrame) -> None:
    df.loc[100, "flexor_mm"] = np.nan
    df.loc[100, "label_ok"] = True


def _constant_extensor(df: pd.DataFrame) -> None:
    df["extensor_mm"] = 1.5


@pytest.mark.parametrize(
    ("edit", "overrides", "match"),
    [
        (
            _nan_flexor,
            [],
            r"twin-s2\.parquet: session 'twin-s2', row 100 \(frame \d+\): column "
            r"'flexor_mm' is NaN",
        ),
        (lambda df: None, ["session=twin-s2", "split=random"], r"'extensor_mm' is constant"),
        (lambda df: None, ["model.hidden_units=400"], r"training rows .* parameters"),
        (
            lambda df: None,
            ["model.features=[flexor_mm,flexor_load_pct]"],
            r"'flexor_load_pct' is missing",
        ),
    ],
    ids=["nan", "constant", "too-few-rows", "missing-column"],
)
def test_bad_input_is_named_and_nothing_is_written(
    twin_processed, tmp_path, edit, overrides, match
):
    if "constant" in match:
        edit = _constant_extensor
    data = _broken_copy(twin_processed, tmp_path / "data", edit)
    out = tmp_path / "outputs"
    with pytest.raises((TrainingDataError, DatasetError), match=match):
        train.run(_cfg(data, out, "run=bad", *overrides))
    assert not out.exists() or not any(out.iterdir())


def _duplicate_rows(df: pd.DataFrame) -> pd.DataFrame:
    return pd.concat([df, df.iloc[[40, 41]]], ignore_index=True)


def _other_session(df: pd.DataFrame) -> pd.DataFrame:
    df.loc[7:, "session"] = "twin-s1"
    return df


def _label_ok_as_text(df: pd.DataFrame) -> pd.DataFrame:
    df["label_ok"] = df["label_ok"].map(str)
    return df


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (_duplicate_rows, r"twin-s2\.parquet: row \d+: frame \d+ appears more than once \(2 "),
        (_other_session, r"twin-s2\.parquet: row 7: session 'twin-s1' disagrees with the file"),
        (lambda df: df.iloc[:0], r"twin-s2\.parquet: 0 rows"),
        (_label_ok_as_text, r"twin-s2\.parquet: column 'label_ok' has dtype"),
        (
            lambda df: df.drop(columns=["flexor_load"]),
            r"twin-s2\.parquet: column 'flexor_load' is missing \(needed by the model; other",
        ),
    ],
    ids=["duplicate-frames", "session-value", "empty", "dtype", "column-in-one-file"],
)
def test_session_files_that_cannot_be_one_session_are_refused(
    twin_processed, tmp_path, edit, match
):
    dst = tmp_path / "data"
    dst.mkdir()
    for p in twin_processed.glob("*.parquet"):
        shutil.copy(p, dst / p.name)
    path = dst / "twin-s2.parquet"
    edit(pd.read_parquet(path)).to_parquet(path, index=False)
    out = tmp_path / "outputs"
    feats = "model.features=[flexor_mm,extensor_mm,intensity_ratio,flexor_load]"
    with pytest.raises((DatasetError, TrainingDataError), match=match):
        train.run(_cfg(dst, out, "run=bad", feats))
    assert not out.exists() or not any(out.iterdir())


def test_a_session_copied_under_another_name_is_refused(twin_processed, tmp_path):
    dst = tmp_path / "data"
    shutil.copytree(twin_processed, dst)
    df = pd.read_parquet(dst / "twin-s2.parquet")
    df["session"] = "twin-s9"  # renamed consistently: only its rows give it away
    df.to_parquet(dst / "twin-s9.parquet", index=False)
    with pytest.raises(
        DatasetError, match=r"twin-s9\.parquet: the same rows as .*twin-s2\.parquet"
    ):
        train.run(_cfg(dst, tmp_path / "outputs", "run=bad"))


def test_constant_input_error_names_the_sessions(twin_processed, tmp_path):
    data = _broken_copy(twin_processed, tmp_path / "data", _constant_extensor)
    with pytest.raises(DatasetError, match=r"session 'twin-s2': column 'extensor_mm' is const"):
        train.run(_cfg(data, tmp_path / "o", "session=twin-s2", "split=random"))
    # Accepted at the door, a constant input still cannot be learned from: the fold says so.
    with pytest.raises(TrainingDataError, match=r"sessions \['twin-s2'\]"):
        train.run(
            _cfg(
                data, tmp_path / "o", "session=twin-s2", "split=random",
                "validation.allow_constant_inputs=true",
            )
        )  # fmt: skip


@pytest.mark.slow
def test_two_job_local_sweep_writes_one_run_per_job(twin_processed, tmp_path):
    args = [
        sys.executable, "-m", "pipeline.train", "-m", "model.hidden_units=2,3",
        "hydra/launcher=local", f"hydra.sweep.dir={tmp_path / 'multirun'}",
        f"paths.processed={twin_processed}", f"paths.outputs={tmp_path / 'out'}",
        *[o for o in TINY if not o.startswith(("model.hidden_units", "model.train_stride"))],
        "split=random", "model.targets=[theta_total_deg]", "model.train_stride=10",
    ]  # fmt: skip
    proc = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = sorted(p.name for p in (tmp_path / "out").iterdir() if not p.name.startswith("."))
    assert runs == ["fibercal-random-model.hidden_units=2", "fibercal-random-model.hidden_units=3"]
    for name, h in zip(runs, (2, 3), strict=True):
        rec = json.loads(
            (tmp_path / "out" / name / "folds" / "deploy" / "theta_total_deg.json").read_text()
        )
        assert rec["hidden_units"] == h


@pytest.mark.parametrize("kind", ["kinematics", "kinematics_stretch"])
def test_kinematic_prior_is_learned_on_and_the_live_estimator_adds_it_back(
    twin_processed, tmp_path, kind
):
    from pipeline import export
    from pipeline.train.session_shift import CORRECTION_WEIGHTS
    from rig.estimator import LiveEstimator
    from rig.features import KinematicPrior

    feats = "flexor_mm,extensor_mm,intensity_ratio,direction,flexor_stretch_mm,extensor_stretch_mm"
    cfg = _cfg(
        twin_processed, tmp_path, "run=p", f"model.prior={kind}", f"model.features=[{feats}]"
    )
    train.run(cfg)
    fold = fold_dir(tmp_path / "p", "loso-twin-s2")
    pred = pd.read_parquet(fold / "predictions.parquet")
    params, rec = load_model(fold, "theta_total_deg")
    assert rec["prior"] == kind
    p = KinematicPrior("theta_total_deg", stretch=kind == "kinematics_stretch")
    prior = p(*(pred[c] for c in p.inputs))
    np.testing.assert_allclose(pred["prior_theta_total_deg"], prior, rtol=0, atol=1e-9)
    if kind == "kinematics_stretch":  # the stretch moves the prior off the plain geometry
        plain = KinematicPrior("theta_total_deg")(pred["flexor_mm"], pred["extensor_mm"])
        assert np.abs(prior - plain).max() > 0.5
    # On an unseen session the correction counts with the weight the other folds chose.
    w = rec["correction_weight"]
    assert w in CORRECTION_WEIGHTS
    net = mlp_predict_numpy(pred[rec["features"]].to_numpy(), params)
    np.testing.assert_allclose(pred["pred_theta_total_deg"], prior + w * net, rtol=0, atol=1e-9)
    _, rec_f = load_model(fold, "force_n")
    assert rec_f["prior"] == "none"  # no geometry prior for a force
    # Exported, the rig's estimator adds the same prior: the random fold's numbers to 1e-9.
    models = tmp_path / "models"
    over = [f"paths.outputs={tmp_path}", f"paths.models={models}", f"paths.reports={tmp_path}"]
    export.run(
        compose([*over, "export.run=p", "export.fold=random", "export.targets=[theta_total_deg]"])
    )
    est = LiveEstimator.load(models / "theta_total_deg" / "latest")
    dep = pd.read_parquet(fold_dir(tmp_path / "p", "random") / "predictions.parquet")
    extra = {c: dep[c].to_numpy() for c in rec["features"] if c not in ("flexor_mm", "extensor_mm")}
    ratio = extra.pop("intensity_ratio")
    e = est.estimate(dep["flexor_mm"].to_numpy(), dep["extensor_mm"].to_numpy(), ratio, **extra)
    np.testing.assert_allclose(e.value, dep["pred_theta_total_deg"], rtol=0, atol=1e-9)
    one = est.estimate(
        float(dep["flexor_mm"][0]), float(dep["extensor_mm"][0]), float(ratio[0]),
        **{k: float(v[0]) for k, v in extra.items()},
    )  # fmt: skip
    assert one.value == pytest.approx(float(dep["pred_theta_total_deg"][0]), abs=1e-9)
    # The deploy network carries the session interval on top of its own std.
    export.run(
        compose([*over, "export.run=p", "export.targets=[theta_total_deg]", "export.force=true"])
    )
    deploy_est = LiveEstimator.load(models / "theta_total_deg" / "latest")
    params_d, rec_d = load_model(fold_dir(tmp_path / "p", "deploy"), "theta_total_deg")
    x = dep[rec_d["features"]].to_numpy()
    _, net_std = mlp_predict_numpy(x, params_d, return_std=True)
    e = deploy_est.estimate(
        dep["flexor_mm"].to_numpy(), dep["extensor_mm"].to_numpy(), ratio, **extra
    )
    w_d = rec_d["correction_weight"]
    assert deploy_est.correction_weight == w_d
    # Its std: the weighted network std and the session curve's prior predictive.
    interval = SessionPrior.from_json(rec_d["session_calibration"]).predictive()
    assert interval is not None
    # Rows a little outside the deploy network's own input range get its std widened first.
    xs = 2.0 * (x - params_d["x_min"]) / (params_d["x_max"] - params_d["x_min"]) - 1.0
    widen = 1.0 + deploy_est.std_widen_per_unit * np.clip(np.abs(xs).max(axis=1) - 1.0, 0.0, None)
    want = interval.apply(np.asarray(e.value), w_d * net_std * widen, dep["direction"].to_numpy())[
        1
    ]
    np.testing.assert_allclose(e.std, want, atol=1e-9)
