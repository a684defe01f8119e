"""Train stage: Bayesian-regularised networks, one per target and fold, into ``outputs/<run>/``.

``python -m pipeline.train`` reads every processed session under ``paths.processed`` (or
``session=``), builds the folds of ``split`` (:mod:`pipeline.folds`) and fits a
:class:`~pipeline.train.brnn.BayesianRegularizedMLP` per target of ``model`` and fold in
``train.n_jobs`` workers. Everything is checked before the first fit; the run is written whole
(:func:`pipeline.files.whole_folder`) under ``outputs/.<run>.lock``; its format is
:mod:`pipeline.runs`. See docs/pipeline.md (train) and docs/design.md §6.
"""

from __future__ import annotations

import functools
import json
import logging
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from joblib import Parallel, delayed
from omegaconf import DictConfig, OmegaConf

import pipeline
from pipeline.config import Config, validate_config
from pipeline.dataset import processed_path, read_sessions
from pipeline.files import clear_leftovers, dies_with_this_process, exclusive_lock, whole_folder
from pipeline.folds import (
    ANGLE_TARGETS,
    Fold,
    check_columns,
    check_inputs,
    make_folds,
    task_seed,
    training_rows,
)
from pipeline.progress import progress_bar
from pipeline.runs import (
    RUN_SCHEMA_VERSION,
    RunError,
    fold_dir,
    read_run,
    save_model,
    sha256_file,
    write_json,
)
from pipeline.stage import TrainSummary
from pipeline.train.session_shift import add_session_shift
from pipeline.validation import check_table, limits_of
from rig.estimator.mlp import n_parameters
from rig.features import FEATURE_UNITS, KinematicPrior, make_prior

if TYPE_CHECKING:
    from pipeline.train.brnn import BayesianRegularizedMLP

log = logging.getLogger(__name__)


def __getattr__(name: str) -> Any:
    """``pipeline.train.BayesianRegularizedMLP``, imported on first use (torch, scikit-learn)."""
    if name == "BayesianRegularizedMLP":
        from pipeline.train.brnn import BayesianRegularizedMLP

        return BayesianRegularizedMLP
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load_training_data(cfg: Config) -> tuple[pd.DataFrame, dict[str, str]]:
    """The pooled processed sessions and ``{path: sha256}`` of every file read, each session
    checked against the rig's ranges first (:mod:`pipeline.validation`)."""
    pdir = Path(cfg.paths.processed)
    limits = limits_of(cfg)
    need_labels = any(t in ANGLE_TARGETS for t in cfg.model.targets)

    def check(df: pd.DataFrame, path: Path) -> None:
        check_table(df, str(path), limits, cfg.validation, need_labels=need_labels)

    if cfg.session:
        paths = [processed_path(pdir, cfg.session)]
        df = read_sessions(pdir, [cfg.session], check=check)
    else:
        paths = sorted(pdir.glob("*.parquet"))
        df = read_sessions(pdir, check=check)
    return df, {str(p): sha256_file(p) for p in paths}


def truncated_sessions(files: dict[str, str], allow: bool) -> dict[str, str]:
    """``{session: why}`` for each processed file whose recording was cut short, as its align
    report beside it says (``<session>.report.json``, ``truncated``).

    A truncated session trains on part of its protocol (a sweep that never came back, no
    press): refused, naming the session and the report, unless ``allow``
    (``validation.allow_truncated``), when it is a warning. Either way the run records it.
    """
    out = {}
    for path in map(Path, files):
        report = path.with_name(f"{path.stem}.report.json")
        try:
            why = json.loads(report.read_text()).get("truncated")
        except (OSError, ValueError, AttributeError):
            continue  # no report (a table not written by align): nothing is known of it
        if not why:
            continue
        out[path.stem] = str(why)
        message = f"{path.stem}: its recording is truncated ({why}; {report})"
        if not allow:
            raise ValueError(
                f"{message}: it would train on part of its protocol; capture it again, or pass "
                "validation.allow_truncated=true to train on it"
            )
        log.warning("%s (accepted: validation.allow_truncated=true)", message)
    return out


def fit_one(
    X: np.ndarray,
    y: np.ndarray,
    opts: dict[str, Any],
    model_cfg: dict[str, Any],
    seed: int,
    label: str,
    n_threads: int,
    progress: bool,
) -> BayesianRegularizedMLP:
    """Fit one network (runs in a worker); the bar shows epoch, F, gamma and mu."""
    # Imported where a network is fitted: torch and scikit-learn cost seconds of start-up that
    # a refused, up-to-date or sweep-launching train process never needs.
    from pipeline.train.brnn import BayesianRegularizedMLP

    bar = progress_bar(
        total=opts["epochs"],
        desc=label,
        leave=False,
        disable=not progress,
        mininterval=0.5,
        nested=True,  # one bar per worker job: a log gets the run's line instead
    )

    def on_epoch(epoch: int, F: float, gamma: float, mu: float) -> None:
        if epoch % 10 == 0 or epoch == opts["epochs"]:
            bar.n = epoch
            bar.set_postfix(F=f"{F:.4g}", gamma=f"{gamma:.1f}", mu=f"{mu:.1e}", refresh=True)

    model = BayesianRegularizedMLP(
        hidden_units=int(opts["hidden_units"]),
        n_restarts=int(opts["n_restarts"]),
        epochs=int(opts["epochs"]),
        mu=model_cfg["mu"],
        mu_max=model_cfg["mu_max"],
        min_grad=model_cfg["min_grad"],
        random_state=seed,
        callback=on_epoch if progress else None,
        n_threads=n_threads,
    )
    model.fit(X, y)
    bar.close()
    model.callback = None  # a closure does not pickle back to the parent
    return model


def plan(cfg: Config, df: pd.DataFrame, folds: list[Fold], source: str) -> list[dict[str, Any]]:
    """Every (fold, target) fit with its rows, checked before any work starts."""
    tasks = []
    for target in cfg.model.targets:
        opts = cfg.model.for_target(target)
        check_columns(df, [*opts["features"], target], source)
        for fold in folds:
            idx, counts = training_rows(
                df, fold.train, opts["features"], target, opts["train_stride"]
            )
            p = n_parameters(len(opts["features"]), int(opts["hidden_units"]))
            check_inputs(df, idx, opts["features"], target, p, fold.name)
            tasks.append(
                {"fold": fold, "target": target, "opts": opts, "idx": idx, "counts": counts}
            )
    return tasks


def prior_values(prior: KinematicPrior | None, df: pd.DataFrame) -> np.ndarray:
    """The prior of every row of ``df`` (0 without one): what the network's output is added to."""
    if prior is None:
        return np.zeros(len(df))
    return prior(*(df[c].to_numpy(np.float64) for c in prior.inputs))


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    return float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2))) if ok.any() else float("nan")


def predict_finite(
    predict: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], X: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``predict``'s mean and std on the rows of ``X`` whose inputs are all finite; NaN on the
    others, which the network refuses."""
    mean, std = np.full(len(X), np.nan), np.full(len(X), np.nan)
    ok = np.isfinite(X).all(axis=1)
    if ok.any():
        mean[ok], std[ok] = predict(X[ok])
    return mean, std


def _comparable(config: dict[str, Any]) -> dict[str, Any]:
    """The parts of a resolved config that change what train computes."""
    return {k: config.get(k) for k in ("model", "split", "sessions")}


def needs_run(cfg: DictConfig) -> bool:
    """Whether ``outputs/<run>`` is missing, or was trained on other processed files (by path or
    SHA-256) or another model, split or session list than ``cfg`` gives."""
    run_dir = Path(cfg.paths.outputs) / str(cfg.run)
    try:
        info = read_run(run_dir)
    except RunError:
        return True
    # Train records every file it read as str(path) of this same glob, with its SHA-256.
    files = info.get("training_files", {})
    processed = sorted(Path(cfg.paths.processed).glob("*.parquet"))
    if {str(p) for p in processed} != set(files):
        return True
    if any(sha256_file(p) != files[str(p)] for p in processed):
        return True
    current = OmegaConf.to_container(cfg, resolve=True)
    return _comparable(current) != _comparable(info.get("config", {}))


class TrainBusy(RuntimeError):
    """Another process is training the same run name."""


def run(cfg: DictConfig) -> TrainSummary:
    """Train every target on every fold as configured; return a summary of the run.

    Raises :class:`TrainBusy` while another train of the same run name holds its lock.
    """
    typed = validate_config(cfg)
    out = Path(typed.paths.outputs) / typed.run

    def refuse(holder: str) -> TrainBusy:
        return TrainBusy(
            f"{out}: run {typed.run} is being trained by another process (pid {holder}); wait "
            "for it to finish or choose another run=<name>"
        )

    wall0 = time.perf_counter()
    for stale in clear_leftovers(out.parent):
        log.warning("removed %s, left by a train that was killed", stale)
    if out.exists() and not typed.overwrite:
        raise FileExistsError(f"{out}: run exists; pass overwrite=true or another run=<name>")
    # Bad input is refused before the lock, so a refused run writes nothing at all.
    df, files = load_training_data(typed)
    truncated = truncated_sessions(files, typed.validation.allow_truncated)
    source = ", ".join(files) or typed.paths.processed
    folds = make_folds(df, typed.split)
    tasks = plan(typed, df, folds, source)
    with exclusive_lock(out.with_name(f".{out.name}.lock"), refuse):
        return _fit_and_write(cfg, typed, out, df, files, folds, tasks, wall0, truncated)


def _fit_and_write(
    cfg: DictConfig,
    typed: Config,
    out: Path,
    df: pd.DataFrame,
    files: dict[str, str],
    folds: list[Fold],
    tasks: list[dict[str, Any]],
    wall0: float,
    truncated: dict[str, str],
) -> dict[str, Any]:
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    assert isinstance(model_cfg, dict)
    t = typed.train
    for task in tasks:
        task["prior"] = make_prior(task["opts"]["prior"], task["target"], typed.rig.finger)
    jobs = (
        delayed(fit_one)(
            df[task["opts"]["features"]].to_numpy(np.float64)[task["idx"]],
            (df[task["target"]].to_numpy(np.float64) - prior_values(task["prior"], df))[
                task["idx"]
            ],
            task["opts"],
            model_cfg,
            task_seed(typed.split.seed, task["fold"].name, task["target"]),
            f"{task['fold'].name}/{task['target']}",
            t.n_threads,
            t.progress,
        )
        for task in tasks
    )
    with progress_bar(
        total=len(tasks), desc=f"train {typed.run}", unit="fits", disable=not t.progress
    ) as bar:
        models = []
        # Workers die with this process even if it is SIGKILLed (pipeline.files).
        pool = Parallel(
            n_jobs=min(t.n_jobs, len(tasks)), return_as="generator", **dies_with_this_process()
        )
        for model in pool(jobs):
            models.append(model)
            bar.update()
    fit_s = time.perf_counter() - wall0

    with whole_folder(out) as tmp:  # the earlier run or this one, never a mix or neither
        summary = _write_run(tmp, typed, cfg, df, files, folds, tasks, models, truncated)
    summary.update(out_dir=str(out), fit_s=round(fit_s, 2))
    summary["wall_s"] = round(time.perf_counter() - wall0, 2)
    return summary


def _label_range(labels: np.ndarray) -> dict[str, float]:
    finite = labels[np.isfinite(labels)]
    if finite.size == 0:
        return {}
    return {"label_min": float(finite.min()), "label_max": float(finite.max())}


def _write_run(
    tmp: Path,
    typed: Config,
    cfg: DictConfig,
    df: pd.DataFrame,
    files: dict[str, str],
    folds: list[Fold],
    tasks: list[dict[str, Any]],
    models: list[BayesianRegularizedMLP],
    truncated: dict[str, str],
) -> dict[str, Any]:
    summary: dict[str, Any] = {"run": typed.run, "fits": len(tasks), "excluded_label": {}}
    summary["truncated"] = truncated
    by_fold: dict[str, list[tuple[dict[str, Any], BayesianRegularizedMLP]]] = {}
    for task, model in zip(tasks, models, strict=True):
        by_fold.setdefault(task["fold"].name, []).append((task, model))
    fold_info = []
    for fold in folds:
        fdir = fold_dir(tmp, fold.name)
        test = df.iloc[fold.test].reset_index(drop=True)
        used = df.iloc[fold.train][["session", "frame"]].reset_index(drop=True)
        for task, model in by_fold[fold.name]:
            target, opts = task["target"], task["opts"]
            X_test = test[opts["features"]].to_numpy(np.float64)
            mean, test[f"std_{target}"] = predict_finite(
                functools.partial(model.predict, return_std=True), X_test
            )
            test[f"pred_{target}"] = mean + prior_values(task["prior"], test)
            if task["prior"] is not None:
                # What the network's correction was added to: session_shift may shrink it.
                test[f"prior_{target}"] = prior_values(task["prior"], test)
            used[f"used_{target}"] = np.isin(fold.train, task["idx"])
            train_pred = model.predict(df[opts["features"]].to_numpy(np.float64)[task["idx"]])
            train_pred = train_pred + prior_values(task["prior"], df)[task["idx"]]
            record = {
                "fold": fold.name,
                "n_train": task["counts"]["used"],
                "n_excluded_label": task["counts"]["excluded_label"],
                "train_stride": opts["train_stride"],
                "prior": opts["prior"] if task["prior"] is not None else "none",
                "train_rmse": _rmse(train_pred, df[target].to_numpy(np.float64)[task["idx"]]),
                # The labels' range the fit saw: the estimator refuses estimates beyond it.
                **_label_range(df[target].to_numpy(np.float64)[task["idx"]]),
            }
            if len(test):
                record["test_rmse_labels"] = _rmse(test[f"pred_{target}"], test[target])
            save_model(fdir, target, model, opts["features"], record)
            summary["excluded_label"][f"{fold.name}/{target}"] = record["n_excluded_label"]
        fdir.mkdir(parents=True, exist_ok=True)
        test.to_parquet(fdir / "predictions.parquet", index=False)
        used.to_parquet(fdir / "train_rows.parquet", index=False)
        fold_info.append(
            {
                "name": fold.name,
                "train_sessions": fold.sessions(df, "train"),
                "test_sessions": fold.sessions(df, "test"),
                "n_train": int(fold.train.size),
                "n_test": int(fold.test.size),
            }
        )
    add_session_shift(tmp, folds, list(typed.model.targets), typed.model.correction_weight_by)
    features = sorted(
        {f for t in typed.model.targets for f in typed.model.for_target(t)["features"]}
    )
    resolved = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(resolved, dict)
    resolved.pop("hydra", None)
    write_json(
        tmp / "run.json",
        {
            "schema_version": RUN_SCHEMA_VERSION,
            "run": typed.run,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "software_version": getattr(pipeline, "__version__", _version()),
            "config": resolved,
            "features": typed.model.features,
            "feature_units": {f: FEATURE_UNITS.get(f, "") for f in features},
            "target_features": {
                t: typed.model.for_target(t)["features"] for t in typed.model.targets
            },
            "targets": list(typed.model.targets),
            "split": typed.split.kind,
            "sessions": sorted(df["session"].unique().tolist()),
            "training_files": files,
            "folds": fold_info,
            # Sessions whose recording was cut short, trained on with validation.allow_truncated.
            "truncated_sessions": truncated,
        },
    )
    summary["folds"] = [f["name"] for f in fold_info]
    return summary


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fibercal")
    except PackageNotFoundError:
        return "unknown"


def format_summary(summary: TrainSummary) -> str:
    """A short closing block for the terminal."""
    excluded = sorted(set(summary["excluded_label"].values()))
    return (
        f"run {summary['run']} -> {summary['out_dir']}: {summary['fits']} networks over folds "
        f"{', '.join(summary['folds'])} in {summary['wall_s']:.1f} s\n"
        f"  rows without a camera label left out of angle training: {excluded} per fold"
        + "".join(
            f"\n  TRUNCATED recording of {name}: {why}"
            for name, why in summary.get("truncated", {}).items()
        )
    )


def _is_sweep(value: str) -> bool:
    """Hydra sweep syntax: ``a,b`` (outside brackets) or ``range(...)``/``choice(...)``/..."""
    if value.startswith(("range(", "choice(", "glob(", "interval(")):
        return True
    return "," in value and not value.startswith(("[", "{", "'", '"'))


def multirun_name(cfg: DictConfig, argv: list[str] | None = None) -> None:
    """In a sweep, give every job its own run directory: ``<run>-<its swept values>``."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized():
        return
    hc = HydraConfig.get()
    if hc.mode != RunMode.MULTIRUN or any(o.startswith("run=") for o in hc.overrides.task):
        return
    args = sys.argv[1:] if argv is None else argv
    swept = {a.split("=", 1)[0] for a in args if "=" in a and _is_sweep(a.split("=", 1)[1])}
    mine = [o for o in hc.overrides.task if o.split("=", 1)[0] in swept]
    suffix = ",".join(mine).replace("/", "_") or str(hc.job.num)
    cfg.run = f"{cfg.run}-{suffix}"
