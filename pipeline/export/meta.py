"""What goes into an artifact's ``model.json``: the metadata :mod:`pipeline.export` writes.

Keys (:data:`rig.estimator.artifact.MODEL_KEYS` and more): ``inputs`` (name, unit, training range),
``scaling``, ``output``, ``network``, ``validity`` (the estimator's rules), ``front_end``
(direction deadband, I0 rule, motor and board geometry from the run's resolved config),
``metrics`` (``training``: the fit's own figures; ``evaluation``: the run's
``reports/<run>/metrics.json`` copied as it is when it evaluates this very run, else ``None``
with ``not_evaluated`` saying why), ``training`` (run, fold, sessions, rows,
SHA-256 of every training file), ``source`` (hashes of the files the version came from, so
an identical re-export is recognised), the resolved ``config`` and the ``export_config``.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
from pathlib import Path
from typing import Any

import numpy as np

import rig
from pipeline.config import ExportConfig
from pipeline.export.model_card import unit_of
from pipeline.runs import fold_dir, sha256_file
from rig.config import default_rig
from rig.estimator.artifact import SCHEMA_VERSION, canonical_json, sha256_bytes
from rig.features import DIRECTION_DEADBAND_MM, DIRECTION_SLIP_MM, FEATURE_UNITS


def source_hashes(
    run_dir: Path, fold: str, target: str, metrics_path: Path, ec: ExportConfig
) -> dict:
    fdir = fold_dir(run_dir, fold)
    src = {
        "run_dir": str(run_dir),
        "fold": fold,
        "run_json_sha256": sha256_file(run_dir / "run.json"),
        "weights_sha256": sha256_file(fdir / f"{target}.npz"),
        "record_sha256": sha256_file(fdir / f"{target}.json"),
        "metrics_sha256": sha256_file(metrics_path) if metrics_path.is_file() else None,
        "validity": validity_rules(ec),
    }
    src["digest"] = sha256_bytes(canonical_json({k: v for k, v in src.items() if k != "run_dir"}))
    return src


def validity_rules(ec: ExportConfig) -> dict[str, float]:
    return {
        "range_margin_fraction": ec.range_margin_fraction,
        "std_widen_per_unit": ec.std_widen_per_unit,
        "stale_after_s": ec.stale_after_s,
    }


def front_end_params(config: dict[str, Any]) -> dict[str, Any]:
    rig_cfg = config.get("rig", {}) if isinstance(config, dict) else {}
    default = default_rig()
    return {
        "direction_deadband_mm": DIRECTION_DEADBAND_MM,
        "direction_slip_mm": DIRECTION_SLIP_MM,
        "i0": "median of the rest-phase photodiode counts (rig.features.i0_from_rest_counts)",
        "motor": rig_cfg.get("motor") or dataclasses.asdict(default.motor),
        "board": rig_cfg.get("board") or dataclasses.asdict(default.board),
        # The stretch features' compliance (rig.features.tendon_stretch_mm_from_loads).
        "tendon_compliance_mm_per_n": (rig_cfg.get("finger") or {}).get(
            "tendon_compliance_mm_per_n", default.finger.tendon_compliance_mm_per_n
        ),
        "rest_loads": "median of the rest-phase present loads "
        "(rig.features.rest_loads_from_samples)",
        # The flexor stretch from present load or from the tendon's load cell, as align made it.
        "tension_source": (config.get("align") or {}).get("tension_source", "present_load")
        if isinstance(config, dict)
        else "present_load",
        # The loads' low-pass before the stretch (rig.features.smooth_loads), as align made it;
        # a run whose config does not name it was aligned before the loads were smoothed.
        "load_tau_s": float((config.get("align") or {}).get("load_tau_s", 0.0))
        if isinstance(config, dict)
        else 0.0,
    }


def prior_meta(record: dict[str, Any], config: dict[str, Any]) -> dict[str, Any] | None:
    """What the network's output is added to (``None``: nothing), with the geometry it needs."""
    kind = record.get("prior", "none")
    if kind in (None, "none"):
        return None
    finger = (config.get("rig") or {}).get("finger")
    if finger is None:
        raise ValueError("export: the run's config has no rig.finger for its kinematic prior")
    return {"kind": kind, "finger": finger}


#: Record keys that are not figures of the fit.
_NOT_METRICS = {"target", "features", "x_min", "x_max", "y_min", "y_max", "restarts"}
_NOT_METRICS |= {"label_min", "label_max"}


def label_range(record: dict[str, Any]) -> dict[str, float]:
    """``output.train_min``/``train_max``: the training labels' range, where train recorded it."""
    if "label_min" not in record or "label_max" not in record:
        return {}
    return {"train_min": float(record["label_min"]), "train_max": float(record["label_max"])}


def build_meta(
    run_dir: Path,
    info: dict[str, Any],
    target: str,
    version: str,
    params: dict[str, Any],
    record: dict[str, Any],
    evaluation: dict[str, Any] | None,
    metrics_path: Path,
    source: dict[str, Any],
    ec: ExportConfig,
    not_evaluated: str | None = None,
) -> dict[str, Any]:
    """The content of ``model.json`` (keys: :data:`rig.estimator.artifact.MODEL_KEYS` and more);
    ``evaluation`` only of this very run (:func:`~pipeline.export.model_card.evaluation_of_run`),
    else ``None`` and ``not_evaluated`` says why."""
    features = list(record.get("features") or info["features"])
    units = {**FEATURE_UNITS, **(info.get("feature_units") or {})}
    x_min, x_max = np.asarray(params["x_min"]), np.asarray(params["x_max"])
    y_min, y_max = float(params["y_min"][0]), float(params["y_max"][0])
    half = 0.5 * (y_max - y_min)
    beta = float(params["beta"][0])
    fold_info = next((f for f in info.get("folds", []) if f.get("name") == ec.fold), {})
    training_metrics = {k: v for k, v in record.items() if k not in _NOT_METRICS}
    training_metrics["noise_std"] = math.sqrt(0.5 / beta) * half
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": "fibercal.model",
        "target": target,
        "version": version,
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "software_version": rig.__version__,
        # The training labels' range: the live estimator flags an estimate beyond it.
        "output": {
            "name": target,
            "unit": unit_of(target),
            **label_range(record),
        },
        "inputs": [
            {
                "name": name,
                "unit": units.get(name, unit_of(name)),
                "train_min": float(lo),
                "train_max": float(hi),
            }
            for name, lo, hi in zip(features, x_min, x_max, strict=True)
        ],
        "scaling": {
            "method": "mapminmax to [-1, 1]: xs = 2 (x - x_min) / (x_max - x_min) - 1",
            "x_min": x_min.tolist(),
            "x_max": x_max.tolist(),
            "y_min": y_min,
            "y_max": y_max,
        },
        "network": {
            "kind": "one tanh hidden layer, linear output, trainbr (pipeline.train.brnn)",
            "hidden_units": int(params["hidden_units"]),
            "n_parameters": int(np.asarray(params["covariance"]).shape[-1]),
            **{k: record[k] for k in ("alpha", "beta", "gamma", "log_evidence") if k in record},
            **{k: record[k] for k in ("n_iter", "stop_reason") if k in record},
        },
        "validity": validity_rules(ec),
        "front_end": front_end_params(info.get("config") or {}),
        "prior": prior_meta(record, info.get("config") or {}),
        # The estimate is prior + correction_weight * network, its std the weighted network std
        # and session_shift_std in quadrature (pipeline.train.session_shift).
        "correction_weight": float(record.get("correction_weight", 1.0)),
        "session_shift_std": float(record.get("session_shift_std", 0.0)),
        # How far sessions move this target, the prior of a session calibration
        # (rig.estimator.session_calibration, pipeline.calibrate); None without a routine in
        # training.
        "session_calibration_prior": record.get("session_calibration"),
        "metrics": {
            "training": training_metrics,
            "evaluation": evaluation,
            "evaluation_file": str(metrics_path) if evaluation is not None else None,
            "not_evaluated": not_evaluated if evaluation is None else None,
        },
        "training": {
            "run": info.get("run", run_dir.name),
            "run_dir": str(run_dir),
            "fold": ec.fold,
            "sessions": list(fold_info.get("train_sessions") or info.get("sessions") or []),
            "n_train": fold_info.get("n_train", record.get("n_train")),
            "split": info.get("split") or {},
            "features": features,
            "targets": list(info.get("targets", [])),
            "training_files": dict(info.get("training_files") or {}),
            "run_software_version": info.get("software_version"),
        },
        "source": source,
        "config": info.get("config") or {},
        "export_config": dataclasses.asdict(ec),
    }
