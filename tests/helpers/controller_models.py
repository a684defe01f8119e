"""Estimator artifacts for the controller tests, trained on the twin the controllers then drive.

The training rows come from twin sessions driven through a protocol without the camera (the
controllers never see it): motor ticks and photodiode counts turned into features by the same
front end the live estimator uses, labelled with the twin's truth (a stand-in for camera labels
good to about 0.2 deg). Networks are small and briefly trained, so this takes seconds; they are
exported with the real ``pipeline.export`` into a temporary models folder.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

import rig
from pipeline.capture.protocols import build_timeline
from pipeline.config import compose, validate_config
from pipeline.export import export_target
from pipeline.runs import DEPLOY_FOLD, fold_dir, save_model, write_json
from pipeline.train.brnn import BayesianRegularizedMLP
from rig.controllers.feedback.loop import EstimatorLoop
from rig.estimator import LiveEstimator
from rig.estimator.front_end import NotZeroedError
from rig.features import FEATURE_UNITS, make_prior
from rig.twin import make_twin_rig

FEATURES = ["flexor_mm", "extensor_mm", "intensity_ratio"]


def record_twin_rows(
    protocol: str, seed: int, rate_hz: float = 50.0, overrides: tuple[str, ...] = ()
) -> pd.DataFrame:
    """Drive one twin session through ``protocol``; one row per control tick."""
    cfg = validate_config(compose([f"protocol={protocol}", f"rig.seed={seed}", *overrides]))
    rig_cfg = dataclasses.replace(cfg.rig, seed=seed)
    timeline = build_timeline(cfg.protocol, rig_cfg.finger, seed)
    # No estimator yet: the loop's own front end turns the streams into features.
    loop = EstimatorLoop(rig_cfg, {}, rig=make_twin_rig(rig_cfg), rate_hz=rate_hz)
    rows = []
    try:
        loop.start(rest_s=1.0)
        t_start = loop.now_s()
        while (t := loop.tick()) - t_start < timeline.duration_s:
            sp = timeline.setpoint_at(t - t_start)
            loop.rig.stage.set_surface(sp.segment.surface)
            loop.rig.stage.move_to(sp.depth_mm)
            loop.command_total(sp.total_deg)
            loop.feedback(t)
            try:
                features = loop.front_end.features(t)
            except NotZeroedError:  # no photodiode sample since the re-zero yet
                continue
            rows.append({"t_s": t, "surface": sp.segment.surface, **features})
    finally:
        loop.stop()
    df = pd.DataFrame(rows)
    abs_t = df["t_s"].to_numpy()
    df["theta_total_deg"] = loop.truth_at(abs_t, "theta_total_deg")
    df["force_n"] = loop.truth_at(abs_t, "force_n")
    df["session"] = f"ctl-s{seed}"
    return df


def export_estimators(
    root: Path,
    data: pd.DataFrame,
    targets: dict[str, dict],
    hidden_units: int = 8,
    epochs: int = 150,
) -> dict[str, Path]:
    """Fit one network per target on ``data`` and export it; return artifact paths by target.

    ``targets`` maps a target column to its options: ``where`` (a row filter ``{column:
    value}``, e.g. only contact rows for the force model), ``features`` (default the thesis's
    three) and ``prior`` (``"kinematics"``: learn the correction to the tendon kinematics, as
    fibercal's default model does, so the estimate carries over to another session's fibre).
    """
    composed = compose([f"paths.models={root / 'models'}"])
    cfg = validate_config(composed)
    config = OmegaConf.to_container(composed, resolve=True)
    run_dir = root / "outputs" / "ctl"
    deploy = fold_dir(run_dir, DEPLOY_FOLD)
    for j, (target, opts) in enumerate(targets.items()):
        rows = data
        for col, value in opts.get("where", {}).items():
            rows = rows[rows[col] == value]
        features = list(opts.get("features", FEATURES))
        prior = make_prior(opts.get("prior", "none"), target, cfg.rig.finger)
        x = rows[features].to_numpy(dtype=np.float64)
        y = rows[target].to_numpy(dtype=np.float64)
        if prior is not None:
            y = y - prior(rows["flexor_mm"].to_numpy(), rows["extensor_mm"].to_numpy())
        model = BayesianRegularizedMLP(
            hidden_units=hidden_units, n_restarts=1, epochs=epochs, random_state=j, n_threads=1
        ).fit(x, y)
        record = {"n_train": len(y), "prior": opts.get("prior", "none") if prior else "none"}
        save_model(deploy, target, model, features, record)
    write_json(
        run_dir / "run.json",
        {
            "schema_version": 1,
            "run": "ctl",
            "created": "2026-01-01T00:00:00+00:00",
            "software_version": rig.__version__,
            "config": config,
            "features": FEATURES,
            "feature_units": {f: FEATURE_UNITS[f] for f in FEATURES},
            "targets": list(targets),
            "split": {"kind": "random"},
            "sessions": sorted(set(data["session"])),
            "training_files": {},
            "folds": [{"name": DEPLOY_FOLD, "n_train": len(data), "n_test": 0}],
        },
    )
    info = {"run": "ctl", "targets": list(targets), "features": FEATURES, "config": config}
    out = {}
    for target in targets:
        res = export_target(run_dir, info, target, root / "models", root / "reports", cfg.export)
        out[target] = Path(res["path"])
        LiveEstimator.load(out[target])  # verified as the rig will load it
    return out


def short_sweep_models(root: Path) -> Path:
    """A small total-angle model (learning on the kinematic prior) of a short twin sweep
    (``SHORT_LIVE``, seed 3), exported into ``root/models``: the live and control tests'."""
    from tests.helpers.settings import SHORT_LIVE

    rows = record_twin_rows("sweep", seed=3, overrides=tuple(SHORT_LIVE))
    opts = {"theta_total_deg": {"prior": "kinematics"}}
    export_estimators(root, rows, opts, hidden_units=3, epochs=30)
    return root / "models"
