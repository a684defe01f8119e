"""A small but real training run in the ``outputs/<run>/`` format (:mod:`pipeline.runs`).

``pipeline.train`` is written elsewhere; export, the model tools and the live estimator are
tested against runs built here the same way: twin-like processed sessions (tendon travel from
:func:`rig.kinematics.tendon_excursions` of random joint angles, a made-up intensity ratio that
falls with bending and stretch, written with :func:`pipeline.dataset.write_processed`), a real
:class:`~pipeline.train.brnn.BayesianRegularizedMLP` fitted on every row (the ``deploy`` fold, saved
with :func:`pipeline.runs.save_model`), its own predictions in ``predictions.parquet``, a
``run.json`` with the SHA-256 of every processed file, and an evaluation ``metrics.json``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

import rig
from pipeline.config import compose
from pipeline.dataset import processed_path, write_processed
from pipeline.runs import DEPLOY_FOLD, fold_dir, save_model, sha256_file, write_json
from pipeline.train.brnn import BayesianRegularizedMLP
from rig.features import FEATURE_UNITS, direction_from_flexor_mm
from rig.kinematics import tendon_excursions

THESIS_FEATURES = ("flexor_mm", "extensor_mm", "intensity_ratio")


@dataclass
class RunFixture:
    """Where the fixture's files are."""

    root: Path
    run_dir: Path
    processed_dir: Path
    reports_dir: Path
    outputs_dir: Path
    models_dir: Path
    run: str
    features: tuple[str, ...]
    targets: tuple[str, ...]

    def moved(self, root: Path) -> RunFixture:
        """The same run's paths under ``root`` (a copy of ``self.root``)."""
        return dataclasses.replace(
            self,
            root=root,
            run_dir=root / "outputs" / self.run,
            processed_dir=root / "processed",
            reports_dir=root / "reports",
            outputs_dir=root / "outputs",
            models_dir=root / "models",
        )

    def overrides(self) -> list[str]:
        """Hydra overrides pointing every path at the fixture."""
        return [
            f"paths.outputs={self.outputs_dir}",
            f"paths.processed={self.processed_dir}",
            f"paths.reports={self.reports_dir}",
            f"paths.models={self.models_dir}",
        ]


def twin_like_session(session: str, n_rows: int, seed: int) -> pd.DataFrame:
    """One processed-like session: random postures, tendon travel, a made-up intensity ratio."""
    rng = np.random.default_rng(seed)
    # Postures up to a 125 deg total, whose tendon travels stay inside rig.motor.safe_travel_mm.
    dip = rng.uniform(0, 40, n_rows)
    pip = rng.uniform(0, 40, n_rows)
    mcp = rng.uniform(0, 45, n_rows)
    flexor, extensor = tendon_excursions(dip, pip, mcp)
    total = dip + pip + mcp
    stretch_mm = 0.05 * flexor + rng.uniform(0.0, 0.3)  # per-session pre-tension
    ratio = (1.0 - 0.0015 * total) * (1.0 - 0.1 * stretch_mm) + 0.002 * rng.normal(size=n_rows)
    # A load cell's 2-norm is never negative.
    force = np.abs(np.clip(0.02 * mcp - 0.5, 0.0, None) + 0.01 * rng.normal(size=n_rows))
    nan = np.full(n_rows, np.nan)
    flexor_noise, extensor_noise = rng.normal(size=n_rows), rng.normal(size=n_rows)
    # The label error of the total, carried by the DIP label: the total stays DIP + PIP + MCP.
    label_error = 0.3 * rng.normal(size=n_rows)
    return pd.DataFrame(
        {
            "t_s": np.arange(n_rows) / 30.0,
            "session": session,
            "frame": np.arange(n_rows, dtype=np.int64),
            "flexor_mm": flexor + 0.01 * flexor_noise,
            "extensor_mm": extensor + 0.01 * extensor_noise,
            "intensity_ratio": ratio,
            "photodiode_v": 4.0 * ratio,
            "force_n": force,
            "theta_dip_deg": dip + label_error,
            "theta_pip_deg": pip,
            "theta_mcp_deg": mcp,
            "theta_total_deg": total + label_error,
            "label_ok": True,
            "direction": direction_from_flexor_mm(flexor),
            "phase": "random",
            "true_theta_dip_deg": dip,
            "true_theta_pip_deg": pip,
            "true_theta_mcp_deg": mcp,
            "true_theta_total_deg": total,
            "true_force_n": nan,
        }
    )


def make_run(
    root: str | Path,
    *,
    run: str = "run-a",
    features: tuple[str, ...] = THESIS_FEATURES,
    targets: tuple[str, ...] = ("theta_total_deg",),
    hidden_units: int = 4,
    epochs: int = 40,
    n_rows: int = 160,
    sessions: tuple[str, ...] = ("s1", "s2"),
    seed: int = 0,
    created: str = "2026-01-01T00:00:00+00:00",
    write_metrics: bool = True,
) -> RunFixture:
    """Write processed sessions, a trained ``deploy`` fold and ``run.json`` under ``root``.

    Returns
    -------
    RunFixture
        The paths; ``overrides()`` points a composed config at them.
    """
    root = Path(root)
    fx = RunFixture(
        root=root,
        run_dir=root / "outputs" / run,
        processed_dir=root / "processed",
        reports_dir=root / "reports",
        outputs_dir=root / "outputs",
        models_dir=root / "models",
        run=run,
        features=tuple(features),
        targets=tuple(targets),
    )
    frames = []
    training_files = {}
    for i, session in enumerate(sessions):
        path = processed_path(fx.processed_dir, session)
        if not path.is_file():
            write_processed(twin_like_session(session, n_rows, seed=100 + i), path)
        frames.append(pd.read_parquet(path))
        training_files[str(path)] = sha256_file(path)
    data = pd.concat(frames, ignore_index=True)
    x = data[list(features)].to_numpy(dtype=np.float64)

    cfg = compose(
        [
            f"model.features=[{','.join(features)}]",
            f"model.targets=[{','.join(targets)}]",
            f"model.hidden_units={hidden_units}",
            f"model.epochs={epochs}",
            *fx.overrides(),
        ]
    )
    config = OmegaConf.to_container(cfg, resolve=True)
    deploy = fold_dir(fx.run_dir, DEPLOY_FOLD)
    predictions = data[["session", "frame", *features, *targets]].copy()
    # The shape pipeline.evaluate writes: the model on random and unseen-session folds, and on
    # a new session after its routine in each mode (figures made up from the fit's own error).
    metrics: dict = {"run": run, "targets": list(targets), "methods": {"model": {}},
                     "new_session": {}}  # fmt: skip
    for j, target in enumerate(targets):
        y = data[target].to_numpy(dtype=np.float64)
        model = BayesianRegularizedMLP(
            hidden_units=hidden_units,
            n_restarts=1,
            epochs=epochs,
            random_state=seed + j,
            n_threads=1,
        ).fit(x, y)
        mean, std = model.predict(x, return_std=True)
        rmse = float(np.sqrt(np.mean((mean - y) ** 2)))
        save_model(deploy, target, model, list(features), {"n_train": len(y), "train_rmse": rmse})
        predictions[f"pred_{target}"] = mean
        predictions[f"std_{target}"] = std
        metrics["methods"]["model"][target] = {
            "random": {"labels": {"rmse": rmse * 1.2, "mae": rmse, "r": 0.99}},
            "loso": {
                "labels": {"rmse": rmse * 2.0, "mae": rmse * 1.5, "r": 0.97},
                "truth": {"rmse": rmse * 1.9, "coverage_95": 0.93},
            },
        }
        metrics["new_session"][target] = {
            mode: {"rmse_truth": rmse * k, "rmse_labels": rmse * k, "coverage": 0.94, "n": 100}
            for mode, k in (("uncalibrated", 1.9), ("none", 1.7), ("camera", 1.1))
        }
    predictions.to_parquet(deploy / "predictions.parquet", index=False)
    data[["session", "frame"]].to_parquet(deploy / "train_rows.parquet", index=False)
    write_json(
        fx.run_dir / "run.json",
        {
            "schema_version": 1,
            "run": run,
            "created": created,
            "software_version": rig.__version__,
            "config": config,
            "features": list(features),
            "feature_units": {f: FEATURE_UNITS[f] for f in features},
            "targets": list(targets),
            "split": config["split"],
            "sessions": list(sessions),
            "training_files": training_files,
            "folds": [
                {
                    "name": DEPLOY_FOLD,
                    "train_sessions": list(sessions),
                    "test_sessions": list(sessions),
                    "n_train": len(data),
                    "n_test": len(data),
                }
            ],
        },
    )
    if write_metrics:
        metrics["run_json_sha256"] = sha256_file(fx.run_dir / "run.json")
        write_json(fx.reports_dir / run / "metrics.json", metrics)
    return fx
