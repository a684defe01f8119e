"""The shipped model's shape, small, exported once per test run with calibrated versions.

Five targets trained on the shared twin sessions (``twin_processed``) and calibrated by
``pipeline.calibrate.write_adapted``: ``SESSION`` with camera labels for every target,
``PARTIAL`` for the angle targets only. The sessions have no routine, so the fits use a
stand-in prior (:func:`stand_in_prior`). The tests only read this folder: copy it before
changing anything.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

TARGETS = ("theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg", "force_n")
ANGLE_FEATURES = (
    "flexor_mm,extensor_mm,direction,flexor_load,extensor_load,flexor_stretch_mm,"
    "extensor_stretch_mm"
)
#: The session every target is calibrated to, and one only the angle targets are.
SESSION = "twin-s9"
PARTIAL = "twin-s8"
#: The processed session the fits are made on (its labelled rows).
FIT_ON = "twin-s3"


def stand_in_prior(lo: float, hi: float) -> object:
    """A session prior over ``[lo, hi]`` (six knots; sds of a few percent of the span)."""
    from rig.estimator.session_calibration import SessionPrior

    span = hi - lo
    return SessionPrior(
        knots=tuple(float(k) for k in np.linspace(lo, hi, 6)),
        curve_sd=0.05 * span,
        direction_sd=0.01 * span,
        bin_width=span / 20.0,
        residual_sd={"camera": 0.01 * span, "none": 0.02 * span, "uncalibrated": 0.05 * span},
    )


def build(out: Path, processed: Path) -> None:
    """Train, export and calibrate into ``out`` (``out/models``: the models folder)."""
    from pipeline import calibrate, export, train
    from pipeline.config import compose
    from rig.estimator import LiveEstimator
    from rig.estimator.session_calibration import fit_session

    cfg = compose(
        [
            f"paths.processed={processed}",
            f"paths.outputs={out / 'outputs'}",
            "model=fibercal",
            f"model.targets=[{','.join(TARGETS)}]",
            f"model.features=[{ANGLE_FEATURES}]",
            "model.hidden_units=3",
            "model.n_restarts=1",
            "model.epochs=15",
            "model.train_stride=4",
            "split=loso",
            "train.n_jobs=1",
            "train.progress=false",
            "run=b",
        ]
    )
    train.run(cfg)
    models = out / "models"
    over = [f"paths.outputs={out / 'outputs'}", f"paths.models={models}", f"paths.reports={out}"]
    export.run(compose([*over, "export.run=b"]))
    rows = pd.read_parquet(processed / f"{FIT_ON}.parquet")
    rows = rows[rows["label_ok"].astype(bool)].reset_index(drop=True)
    routine = {"rows": len(rows), "t_s": [float(rows["t_s"].min()), float(rows["t_s"].max())]}
    for session, targets in ((SESSION, TARGETS), (PARTIAL, TARGETS[:4])):
        for target in targets:
            base = models / target / "v1"
            est = LiveEstimator.load(base)
            pred = np.asarray(calibrate.estimate_rows(est, rows).value, np.float64)
            labels = rows[target].to_numpy(np.float64)
            prior = stand_in_prior(float(np.nanmin(labels)), float(np.nanmax(labels)))
            fit = fit_session(pred, labels, prior, "camera", rows["direction"].to_numpy(float))
            calibrate.write_adapted(base, session, "camera", fit.to_json(), routine)
