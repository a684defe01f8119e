"""Evaluate stage: a training run against the labels, the truth and the baselines.

``python -m pipeline.evaluate run=<run>`` reads ``outputs/<run>/`` and the processed sessions it
was trained on (their SHA-256 must match), fits every baseline on the model's training rows of
every fold, runs the thesis recipe on the thesis's three protocols with fibercal as deployed
beside it, checks the goals, and writes ``reports/<run>/`` whole (``metrics.json``, plots,
``report.md``). See docs/pipeline.md (evaluate) and docs/design.md §7.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from joblib import Parallel, delayed
from omegaconf import DictConfig, OmegaConf

from pipeline.config import CONFIG_DIR, Config, SplitConfig, validate_config
from pipeline.dataset import read_processed
from pipeline.evaluate.baselines import THESIS_FEATURES, make_baseline
from pipeline.evaluate.report import THESIS_RMSE_DEG, format_summary
from pipeline.evaluate.routine_length import routine_files, routine_length_metrics
from pipeline.evaluate.touch import touch_file, touch_metrics
from pipeline.files import (
    atomic_write,
    clear_leftovers,
    dies_with_this_process,
    is_stale,
    whole_folder,
)
from pipeline.folds import ANGLE_TARGETS, Fold, make_folds, task_seed, training_rows
from pipeline.progress import progress_bar
from pipeline.runs import DEPLOY_FOLD, RunError, fold_dir, read_json, read_run, sha256_file
from pipeline.stage import EvaluateSummary
from pipeline.train.session_shift import pooled_figures
from pipeline.validation import merged_switches, read_checked

log = logging.getLogger(__name__)


def load_run_data(run_dir: Path, cfg: Config | None = None) -> tuple[dict[str, Any], pd.DataFrame]:
    """``run.json`` and the pooled sessions it was trained on, checked against their hashes
    and (with ``cfg``) against the rig's ranges, with the ``validation`` switches of ``cfg``
    and of the run's own config (:mod:`pipeline.validation`)."""
    info = read_run(run_dir)
    frames = []
    for path, digest in info["training_files"].items():
        if not Path(path).is_file():
            raise RunError(f"{run_dir}/run.json: training file {path} is gone")
        if sha256_file(path) != digest:
            raise RunError(f"{path}: changed since run {info['run']} was trained (SHA-256)")
        if cfg is None:
            frames.append(read_processed(path))
            continue
        allow = merged_switches(cfg.validation, (info.get("config") or {}).get("validation"))
        need_labels = any(t in ANGLE_TARGETS for t in info.get("targets", []))
        frames.append(read_checked(path, cfg, need_labels=need_labels, allow=allow))
    df = pd.concat(frames, ignore_index=True)
    df["session"] = df["session"].astype(str)
    return info, df


def run_folds(info: dict[str, Any], df: pd.DataFrame) -> list[Fold]:
    """The run's folds rebuilt from its split config; row counts must match ``run.json``."""
    split = SplitConfig(**info["config"]["split"])
    folds = {f.name: f for f in make_folds(df, split)}
    out = []
    for rec in info["folds"]:
        fold = folds.get(rec["name"])
        if fold is None or fold.train.size != rec["n_train"] or fold.test.size != rec["n_test"]:
            raise RunError(f"run {info['run']}: fold {rec['name']} cannot be rebuilt from its data")
        out.append(fold)
    return out


def thesis_recipe_config() -> dict[str, Any]:
    """``configs/model/thesis.yaml``, the dissertation's recipe, read as it is (no overrides)."""
    data = OmegaConf.to_container(OmegaConf.load(Path(CONFIG_DIR) / "model" / "thesis.yaml"))
    assert isinstance(data, dict)
    return data


def _fit_predict(baseline: Any, X: np.ndarray, y: np.ndarray, X_test: np.ndarray) -> dict:
    t0 = time.perf_counter()
    baseline.fit(X, y)
    mean, std = baseline.predict(X_test)
    extra = {k: getattr(baseline, k) for k in ("n_rows_", "alpha_") if hasattr(baseline, k)}
    return {"mean": mean, "std": std, "fit_s": time.perf_counter() - t0, **extra}


def thesis_protocol_folds(df: pd.DataFrame, sessions: list[str], seed: int) -> list[Fold]:
    """The thesis's 70/30 of each single session and of the first three sessions pooled."""
    out = []
    values = df["session"].to_numpy()
    groups = [[s] for s in sessions] + ([sessions[:3]] if len(sessions) >= 3 else [])
    for group in groups:
        rows = np.flatnonzero(np.isin(values, group))
        perm = np.random.default_rng(seed).permutation(rows.size)
        n_train = round(0.7 * rows.size)
        name = "one-" + group[0] if len(group) == 1 else "three-" + "+".join(group)
        out.append(Fold(name, np.sort(rows[perm[:n_train]]), np.sort(rows[perm[n_train:]])))
    return out


def plan_baselines(
    typed: Config, info: dict[str, Any], df: pd.DataFrame, folds: list[Fold]
) -> list[dict[str, Any]]:
    """(baseline, fold, target) fits: every baseline on every test fold, plus thesis protocols."""
    thesis_cfg = thesis_recipe_config()
    if typed.evaluate.thesis_epochs:
        thesis_cfg["epochs"] = typed.evaluate.thesis_epochs
    tasks = []
    model_features = info.get("target_features", {})
    for fold in folds:
        if fold.name == DEPLOY_FOLD:
            continue
        for target in info["targets"]:
            for name in typed.evaluate.baselines:
                if name == "thesis" and target not in thesis_cfg["targets"]:
                    continue  # the recipe is the thesis's: total angle only
                if name in ("gp", "mlp") and target not in typed.evaluate.costly_targets:
                    continue
                tasks.append((name, fold, target))
    if typed.evaluate.thesis_protocols and "thesis" in typed.evaluate.baselines:
        sessions = sorted(df["session"].unique())
        for fold in thesis_protocol_folds(df, sessions, typed.evaluate.seed):
            tasks.append(("thesis", fold, "theta_total_deg"))
    out = []
    for name, fold, target in tasks:
        est = make_baseline(
            name,
            target,
            thesis_model_cfg=thesis_cfg,
            evaluate_cfg=typed.evaluate,
            finger=typed.rig.finger,
            seed=task_seed(typed.evaluate.seed, name, fold.name, target),
        )
        if est is None:
            continue
        feats = getattr(est, "features", None) or model_features.get(target, info["features"])
        idx, counts = training_rows(df, fold.train, list(feats), target)
        out.append(
            {
                "baseline": name,
                "fold": fold,
                "target": target,
                "est": est,
                "features": feats,
                "idx": idx,
                "counts": counts,
            }
        )
    return out


def _describe(est: Any) -> str:
    """What determines a baseline's fit besides its data: class and hyperparameters."""
    inner = getattr(est, "model", None)
    params = inner.get_params() if inner is not None else vars(est)
    # The finger is described by its values below; a prior is derived from finger and target.
    skip = {"finger", "prior"}
    keep = {k: v for k, v in sorted(params.items()) if not k.endswith("_") and k not in skip}
    if hasattr(est, "finger"):
        keep["finger"] = repr(est.finger)
    return f"{type(est).__name__}{keep}"


def _cache_key(est: Any, X: np.ndarray, y: np.ndarray, X_test: np.ndarray) -> str:
    h = hashlib.sha256(_describe(est).encode())
    for a in (X, y, X_test):
        h.update(np.ascontiguousarray(a).tobytes())
        h.update(str(a.shape).encode())
    return h.hexdigest()[:32]


def _cache_read(path: Path) -> dict[str, Any] | None:
    """A cached fit, or None: missing, or damaged (said, and refitted over)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {"mean": z["mean"], "std": z["std"] if bool(z["has_std"]) else None}
            out.update(json.loads(str(z["extra"])))
        return out
    # np.load's zip reader raises BadZipFile (not an OSError) for a truncated or overwritten
    # entry, EOFError for an empty one.
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        log.warning("%s: damaged baseline-cache entry (%s), fitted again", path, exc)
        return None


def _cache_write(path: Path, res: dict[str, Any]) -> None:
    extra = {k: v for k, v in res.items() if k not in ("mean", "std")}
    std = res["std"] if res["std"] is not None else np.zeros(0)
    atomic_write(path, lambda tmp: _savez(tmp, res, std, extra))


def _savez(tmp: Path, res: dict[str, Any], std: np.ndarray, extra: dict[str, Any]) -> None:
    with open(tmp, "wb") as fh:  # a file object: np.savez would add ".npz" to a path
        np.savez(fh, mean=np.asarray(res["mean"]), std=np.asarray(std),
                 has_std=res["std"] is not None, extra=json.dumps(extra))  # fmt: skip


def fit_baselines(
    tasks: list[dict[str, Any]],
    df: pd.DataFrame,
    n_jobs: int,
    progress: bool = True,
    cache_dir: Path | None = None,
) -> list[dict[str, Any]]:
    """Fit every planned baseline (``n_jobs`` processes); predictions on each fold's test rows.

    With ``cache_dir``, a fit whose estimator and exact data were fitted before is read back
    (content-addressed by SHA-256 of hyperparameters, training and test arrays): the twin is
    deterministic, so ``make all`` on the same seeds refits nothing. Cached entries say so.
    """
    results: list[dict[str, Any] | None] = [None] * len(tasks)
    jobs, where, keys = [], [], []
    for i, t in enumerate(tasks):
        X = df[list(t["features"])].to_numpy(np.float64)
        y = df[t["target"]].to_numpy(np.float64)
        args = (X[t["idx"]], y[t["idx"]], X[t["fold"].test])
        key = _cache_key(t["est"], *args) if cache_dir is not None else ""
        hit = _cache_read(cache_dir / f"{key}.npz") if cache_dir is not None else None
        if hit is not None:
            hit["cached"] = True
            results[i] = hit
            continue
        jobs.append(delayed(_fit_predict)(t["est"], *args))
        where.append(i)
        keys.append(key)
    bar = progress_bar(total=len(jobs), desc="baselines", unit="fits", disable=not progress)
    # Workers die with this process even if it is SIGKILLed (pipeline.files).
    pool = Parallel(
        n_jobs=min(n_jobs, max(len(jobs), 1)), return_as="generator", **dies_with_this_process()
    )
    gen = pool(jobs)
    for i, key, res in zip(where, keys, gen, strict=True):
        if cache_dir is not None:
            _cache_write(cache_dir / f"{key}.npz", res)
        results[i] = res
        bar.update()
    bar.close()
    return [r for r in results if r is not None]


def model_predictions(run_dir: Path, folds: list[Fold]) -> dict[str, pd.DataFrame]:
    """``predictions.parquet`` of every test fold of the run."""
    out = {}
    for fold in folds:
        if fold.name != DEPLOY_FOLD:
            out[fold.name] = pd.read_parquet(fold_dir(run_dir, fold.name) / "predictions.parquet")
    return out


def new_session_metrics(
    run_dir: Path, folds: list[Fold], targets: list[str]
) -> dict[str, dict[str, Any]]:
    """Per target and mode (uncalibrated, camera, none), the held-out sessions' figures after
    their calibration routine (:func:`pipeline.train.session_shift.new_session_scores`), pooled by
    rows and per session. Empty when the sessions have no routine."""
    out: dict[str, dict[str, Any]] = {}
    for target in targets:
        by_mode: dict[str, dict[str, Any]] = {}
        for fold in folds:
            path = fold_dir(run_dir, fold.name) / f"{target}.json"
            if not fold.name.startswith("loso-") or not path.is_file():
                continue
            for mode, fig in (read_json(path).get("new_session") or {}).items():
                by_mode.setdefault(mode, {"sessions": {}})["sessions"][fold.name] = fig
        for entry in by_mode.values():
            entry.update(pooled_figures(list(entry["sessions"].values())))
        if by_mode:
            out[target] = by_mode
    return out


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether ``reports/<run>/metrics.json`` is missing or older than the run's ``run.json``
    or than a routine or touch recording it scores (:mod:`pipeline.evaluate.routine_length`,
    :mod:`pipeline.evaluate.touch`)."""
    typed = validate_config(cfg)
    run_json = Path(typed.paths.outputs) / str(typed.run) / "run.json"
    metrics = Path(typed.paths.reports) / str(typed.run) / "metrics.json"
    if not metrics.is_file() or not run_json.is_file():
        return True
    routines = [p for by_length in routine_files(typed).values() for p in by_length.values()]
    sessions = read_json(run_json).get("sessions", [])
    touches = [touch_file(typed, s) for s in sessions]
    return is_stale(metrics, [run_json, *routines, *[p for p in touches if p.is_file()]])


def run(cfg: DictConfig) -> EvaluateSummary:
    """Evaluate ``outputs/<run>`` into ``reports/<run>``; return the metrics dict."""
    from pipeline.evaluate.deployed import deployed_estimates, deployed_validity
    from pipeline.evaluate.goals import load_goals
    from pipeline.evaluate.report import add_checks, build_metrics, write_report

    typed = validate_config(cfg)
    wall0 = time.perf_counter()
    run_dir = Path(typed.paths.outputs) / typed.run
    out = Path(typed.paths.reports) / typed.run
    clear_leftovers(out.parent)  # what a killed evaluate left behind
    if out.exists() and not typed.overwrite:
        raise FileExistsError(f"{out}: report exists; pass overwrite=true to replace it")
    goals = load_goals()  # a bad goals file fails before any fit
    info, df = load_run_data(run_dir, typed)
    # Which run.json this evaluates: export quotes it only on a version of that very run.
    run_json_sha256 = sha256_file(run_dir / "run.json")
    # The report's folder is claimed before the fits (one that cannot be written fails now, not
    # minutes on), and swapped into place whole: the old report or the new one, never a mix.
    with whole_folder(out) as tmp:
        folds = run_folds(info, df)
        preds = model_predictions(run_dir, folds)
        tasks = plan_baselines(typed, info, df, folds)
        cache = Path(typed.paths.outputs) / ".baseline-cache" if typed.evaluate.cache else None
        results = fit_baselines(tasks, df, typed.evaluate.n_jobs, typed.train.progress, cache)
        deployed = deployed_estimates(run_dir, df, folds, typed.rig.finger)
        metrics = build_metrics(info, df, folds, preds, tasks, results, deployed, goals)
        metrics["run_json_sha256"] = run_json_sha256
        targets = list(info.get("targets", []))
        metrics["new_session"] = new_session_metrics(run_dir, folds, targets)
        metrics["routine_length"] = routine_length_metrics(typed, run_dir, df, folds, targets)
        daily = goals["daily_path"]
        metrics["daily_path_valid"] = deployed_validity(
            run_dir, info, df, folds, [t for t in daily["targets"] if t in targets],
            daily["mode"], typed.export,
        )  # fmt: skip
        metrics["touch"] = touch_metrics(typed, run_dir, info, df, folds, targets, typed.export)
        add_checks(metrics)
        metrics["timing_s"] = {"evaluate": round(time.perf_counter() - wall0, 2)}
        write_report(tmp, metrics, info, df, preds, typed.evaluate.plots)
    metrics["out_dir"] = str(out)
    return metrics


__all__ = [
    "THESIS_FEATURES",
    "THESIS_RMSE_DEG",
    "format_summary",
    "load_run_data",
    "needs_run",
    "run",
    "run_folds",
]
