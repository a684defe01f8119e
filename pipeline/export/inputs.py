"""Export's door: a run is sealed into a version only if what it learned from is physical.

The training files the run recorded (those still there with the recorded SHA-256) are checked
as train checks them (:func:`pipeline.validation.read_checked`), and the ranges each network
was fitted on, which the artifact seals as its validity range, are checked against the rig's
(:func:`pipeline.validation.check_trained_range`): a run trained before these checks, or with
an ``allow_*`` switch, is caught here. The switches of this export and of the run's recorded
config both apply.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.config import Config
from pipeline.runs import fold_dir, read_json, sha256_file
from pipeline.validation import (
    check_trained_range,
    limits_of,
    merged_switches,
    raise_or_warn,
    read_checked,
)
from rig.estimator.mlp import load_params


def check_run_inputs(cfg: Config, run_dir: Path, info: dict[str, Any], targets: list[str]) -> None:
    """Refuse (:class:`pipeline.validation.TableValueError`) a run whose training tables or
    sealed ranges hold values the rig cannot produce, naming the file and the column."""
    from pipeline.folds import ANGLE_TARGETS  # pandas: export starts without it

    allow = merged_switches(cfg.validation, (info.get("config") or {}).get("validation"))
    need_labels = any(t in ANGLE_TARGETS for t in targets)
    for path, digest in (info.get("training_files") or {}).items():
        if Path(path).is_file() and sha256_file(path) == digest:
            read_checked(path, cfg, need_labels=need_labels, allow=allow)
    limits = limits_of(cfg)
    fdir = fold_dir(run_dir, cfg.export.fold)
    for target in targets:
        npz, record_path = fdir / f"{target}.npz", fdir / f"{target}.json"
        if not npz.is_file() or not record_path.is_file():
            continue  # export_target names what is missing
        params = load_params(npz)
        record = read_json(record_path)
        features = list(record.get("features") or info.get("features") or [])
        ranges = [
            (name, float(lo), float(hi))
            for name, lo, hi in zip(features, params["x_min"], params["x_max"], strict=False)
        ]
        if record.get("prior", "none") in (None, "none"):
            # With a prior the network learns the target less the prior: not the label's range.
            ranges.append((target, float(params["y_min"][0]), float(params["y_max"][0])))
        found = [check_trained_range(n, lo, hi, limits, str(npz)) for n, lo, hi in ranges]
        raise_or_warn([v for v in found if v is not None], allow)
