"""``make models``: list, inspect and compare the exported and the session-calibrated versions.

::

    python -m pipeline.models                                   # every version
    python -m pipeline.models models.show=theta_total_deg/v2
    python -m pipeline.models models.compare=[theta_total_deg/v1,v2]

Every version shown is verified with :func:`rig.estimator.artifact.load_artifact`. References and
what each view shows: docs/artifacts.md (``make models``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypedDict

from omegaconf import DictConfig

from pipeline.config import Config, ConfigError, validate_config
from pipeline.export.model_card import headline_metrics
from rig.controllers.grasp.tactile_fit import TARGET as TACTILE_TARGET
from rig.controllers.grasp.tactile_fit import load_tactile_fit
from rig.estimator.artifact import (
    MANIFEST,
    Artifact,
    ArtifactError,
    calibrated_versions,
    list_versions,
    load_artifact,
    sha256_file,
)


def resolve_ref(models_dir: str | Path, ref: str, like: Path | None = None) -> Path:
    """The folder a model reference names (see the module docstring)."""
    path = Path(ref)
    if path.is_dir() and ((path / MANIFEST).is_file() or path.parent == Path(models_dir)):
        return path
    if like is not None and "/" not in ref:
        return like.parent / ref
    return Path(models_dir) / ref


def _load(path: Path) -> tuple[Artifact | None, str]:
    try:
        return load_artifact(path), "ok"
    except ArtifactError as exc:
        return None, f"REFUSED: {exc}"


def calibration_figures(meta: dict[str, Any]) -> dict[str, Any] | None:
    """What a calibrated version's ``session_calibration`` block says of its fit, flat:
    session, labels, base version, routine length (s) and rows, bins, residual sd, and the
    fit's figures where calibrate recorded them; ``None`` for a base version."""
    block = meta.get("session_calibration")
    if not isinstance(block, dict):
        return None
    fit = block.get("fit") or {}
    routine = block.get("routine") or {}
    span = routine.get("t_s") or []
    out = {
        "session": block.get("session"),
        "labels": block.get("labels"),
        "base_version": block.get("base_version"),
        "base_manifest_sha256": block.get("base_manifest_sha256"),
        "routine_s": float(span[1] - span[0]) if len(span) == 2 else None,
        "routine_rows": routine.get("rows"),
        "bins": fit.get("n_bins"),
        "residual_sd": fit.get("residual_sd"),
    }
    figures = block.get("figures") or {}
    for key in ("routine_rms", "base_routine_rms", "held_out_coverage", "identified"):
        if figures.get(key) is not None:
            out[key] = figures[key]
    return out


def _fit_words(cal: dict[str, Any], unit: str) -> str:
    """One line of a calibration: labels, routine, fit, base."""
    parts = [f"labels {cal['labels']}"]
    if cal.get("routine_s") is not None:
        parts.append(f"routine {cal['routine_s']:.1f} s ({cal['routine_rows']} rows)")
    fit = [f"{cal['bins']} bins"]
    if isinstance(cal.get("residual_sd"), float):
        fit.append(f"residual sd {cal['residual_sd']:.3g} {unit}")
    if isinstance(cal.get("routine_rms"), float):
        fit.append(f"routine rms {cal['routine_rms']:.3g} {unit}")
    if isinstance(cal.get("held_out_coverage"), float):
        fit.append(f"held-out coverage {cal['held_out_coverage']:.2f}")
    parts.append("fit " + ", ".join(fit))
    parts.append(f"base {cal['base_version']}")
    return "; ".join(parts)


def _version_row(target: str, path: Path) -> dict[str, Any]:
    art, status = _load(path)
    row: dict[str, Any] = {"target": target, "version": path.name, "status": status}
    if art is not None:
        meta = art.meta
        row.update(
            created=meta.get("created", ""),
            run=meta["training"].get("run", ""),
            n_train=meta["training"].get("n_train"),
            headline=headline_metrics(meta["metrics"].get("evaluation"), art.target, 3),
            unit=art.output_unit,
            calibration=calibration_figures(meta),
        )
    return row


def list_models(models_dir: str | Path) -> list[dict[str, Any]]:
    """One row per version: target, version, status, created, run, rows, headline figures, and
    for a session-calibrated version its calibration (:func:`calibration_figures`)."""
    rows = []
    models_dir = Path(models_dir)
    for target_dir in sorted(p for p in models_dir.iterdir() if p.is_dir()):
        if target_dir.name == TACTILE_TARGET:
            rows += _tactile_rows(target_dir)
            continue
        rows += [_version_row(target_dir.name, path) for _, path in list_versions(target_dir)]
        rows += [_version_row(target_dir.name, path) for path in calibrated_versions(target_dir)]
    return rows


def _tactile_rows(target_dir: Path) -> list[dict[str, Any]]:
    """The tactile pad's tilt fits (``make tactile-tilt-fit``): no network, a line."""
    rows = []
    for _, path in list_versions(target_dir):
        row: dict[str, Any] = {"target": target_dir.name, "version": path.name}
        try:
            fit = load_tactile_fit(path)
        except ArtifactError as exc:
            row["status"] = f"REFUSED: {exc}"
        else:
            row["status"] = "ok"
            row["line"] = (
                f"f(theta) = {fit.p1_per_deg:.5f} theta_deg + {fit.p2:.4f}, RMSE {fit.rmse:.4f}, "
                f"{fit.n_points} points, {fit.material}"
            )
        rows.append(row)
    return rows


def format_list(rows: list[dict[str, Any]], models_dir: str | Path) -> str:
    """The listing as text: base versions per target, then the calibrated ones by session."""
    if not rows:
        return f"{models_dir}: no exported models (run `make export`)"
    lines = [f"models in {models_dir}:"]
    last_target = None
    sessions: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        if row.get("calibration"):
            sessions.setdefault(str(row["calibration"]["session"]), []).append(row)
            continue
        if row["target"] != last_target:
            lines.append(f"  {row['target']}")
            last_target = row["target"]
        if row["status"] != "ok":
            lines.append(f"    {row['version']:<5} {row['status']}")
            continue
        if "line" in row:
            lines.append(f"    {row['version']:<5} {row['line']}")
            continue
        figures = "; ".join(f"{k} {v:.3g}" for k, v in row["headline"]) or "not evaluated"
        lines.append(
            f"    {row['version']:<5} {row['created']:<25} run {row['run']}, "
            f"{row['n_train']} rows; {figures} ({row['unit']})"
        )
    for session, cal_rows in sorted(sessions.items()):
        lines.append(f"  session {session} (calibrated versions)")
        for row in cal_rows:
            name = f"{row['target']}/{row['version']}"
            lines.append(f"    {name:<34} {_fit_words(row['calibration'], row['unit'])}")
    return "\n".join(lines)


def show_model(path: str | Path) -> str:
    """Everything a person checks before using a version, as text."""
    art, status = _load(Path(path))
    if art is None:
        return f"{path}: {status}"
    meta = art.meta
    tr = meta["training"]
    net = meta["network"]
    lines = [
        f"{art.target} {art.version}  ({art.path})  verified: every file matches its manifest",
        f"  created {meta.get('created')}, fibercal {meta['software_version']}, "
        f"schema {meta['schema_version']}",
        f"  output: {art.target} [{art.output_unit}]",
        "  inputs:",
        *(
            f"    {n:<16} [{u}] trained on {lo:.4g} .. {hi:.4g}"
            for n, u, lo, hi in zip(
                art.inputs, art.units, art.train_min, art.train_max, strict=True
            )
        ),
        f"  network: {net.get('hidden_units')} hidden tanh units, {net.get('n_parameters')} "
        f"parameters, gamma {net.get('gamma', float('nan')):.3g}, "
        f"stopped by {net.get('stop_reason')} after {net.get('n_iter')} epochs",
        f"  validity: {json.dumps(meta['validity'])}",
        f"  training: run {tr.get('run')} fold {tr.get('fold')}, {tr.get('n_train')} rows, "
        f"sessions {', '.join(tr.get('sessions', []))}",
        *(f"    {sha[:12]}  {name}" for name, sha in sorted(tr.get("training_files", {}).items())),
    ]
    lines += _calibration_lines(art)
    lines.append(f"  metrics of run {tr.get('run')} ({art.output_unit} or share):")
    figures = headline_metrics(meta["metrics"].get("evaluation"), art.target)
    lines += [f"    {k:<58} {v:.4g}" for k, v in figures] or [
        f"    not evaluated: {meta['metrics'].get('not_evaluated') or 'no figure of it'}"
    ]
    noise = meta["metrics"].get("training", {}).get("noise_std")
    if isinstance(noise, float):
        lines.append(f"    {'training noise std':<58} {noise:.4g}")
    lines.append(f"  card: {art.path / 'card.md'}")
    return "\n".join(lines)


def _calibration_lines(art: Artifact) -> list[str]:
    """The session calibration of a version: what it was fitted on, and how well."""
    cal = calibration_figures(art.meta)
    if cal is None:
        return ["  session calibration: none (a base version)"]
    block = art.meta["session_calibration"]
    base = art.path.parent / str(cal["base_version"]) / MANIFEST
    if not base.is_file():
        same = "the base version is not on disk"
    elif sha256_file(base) == cal["base_manifest_sha256"]:
        same = "its manifest matches the one on disk"
    else:
        same = "CHANGED: its manifest differs from the one calibrated on"
    fit = block.get("fit") or {}
    k = len(fit.get("knots") or [])
    curve = ", ".join(
        f"{x:.3g}: {w:+.3g}"
        for x, w in zip(fit.get("knots") or [], (fit.get("weights") or [])[:k], strict=False)
    )
    lines = [
        f"  session calibration: session {cal['session']}, labels {cal['labels']}, "
        f"base {cal['base_version']} ({same})",
        f"    {_fit_words(cal, art.output_unit)}",
        f"    routine rows from {(block.get('routine') or {}).get('processed_file', '?')}",
        f"    session curve at the knots [{art.output_unit}]: {curve}",
    ]
    if cal.get("identified"):
        lines.append(f"    identified: {cal['identified']}")
    return lines


def flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts as ``{"a.b.c": value}`` (lists stay values)."""
    if not isinstance(node, dict):
        return {prefix: node}
    out: dict[str, Any] = {}
    for k, v in node.items():
        out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def session_effect(base: Artifact, calibrated: Artifact) -> dict[str, Any]:
    """Both versions on the calibrated session's rows after its routine (labelled rows for the
    labels' figures): RMSE vs labels and truth, 95 % coverage, share valid, the rows and the
    file; ``{"missing": <where it looked>}`` when no such rows are on disk."""
    import numpy as np
    import pandas as pd

    from pipeline.calibrate import estimate_rows
    from pipeline.dataset import processed_path
    from pipeline.evaluate.metrics import regression_metrics
    from rig.estimator import LiveEstimator
    from rig.estimator.session_calibration import ROUTINE_PHASES

    cal = calibration_figures(calibrated.meta) or {}
    session = str(cal.get("session"))
    routine_file = (calibrated.meta["session_calibration"].get("routine") or {}).get(
        "processed_file"
    )
    # The session's own table beside its routine's (make session), else the routine's file,
    # which holds the whole session when calibrate read it.
    candidates = (
        [processed_path(Path(routine_file).parent, session), Path(routine_file)]
        if routine_file
        else []
    )
    rows = None
    for path in candidates:
        if path.is_file():
            df = pd.read_parquet(path)
            later = df[~df["phase"].astype(str).isin(ROUTINE_PHASES)].reset_index(drop=True)
            if len(later):
                rows, source = later, path
                break
    if rows is None:
        return {"missing": [str(p) for p in candidates] or ["no routine file recorded"]}
    target = calibrated.target
    labels = rows[target].to_numpy(np.float64).copy()
    if "label_ok" in rows:
        labels[~rows["label_ok"].astype(bool).to_numpy()] = np.nan
    truth_col = f"true_{target}"
    truth = rows[truth_col].to_numpy(np.float64) if truth_col in rows else None
    out: dict[str, Any] = {"file": str(source), "rows": len(rows),
                           "labelled": int(np.isfinite(labels).sum()), "versions": {}}  # fmt: skip
    for art in (base, calibrated):
        e = estimate_rows(LiveEstimator.load(art.path), rows)
        value, std = np.asarray(e.value, np.float64), np.asarray(e.std, np.float64)
        ref = truth if truth is not None else labels
        on_labels = regression_metrics(labels, value)
        on_ref = regression_metrics(ref, value, std)
        out["versions"][art.version] = {
            "rmse_labels": on_labels["rmse"] if on_labels["n"] else None,
            "rmse_truth": regression_metrics(truth, value)["rmse"] if truth is not None else None,
            "coverage_95": on_ref["coverage_95"] if on_ref["n"] else None,
            "valid": float(np.mean(np.asarray(e.valid, bool))),
        }
    return out


def compare_models(path_a: str | Path, path_b: str | Path) -> str:
    """Two versions side by side: headline and training figures, then the config diff; for a
    base version and its session calibration, their effect on that session's rows after the
    routine first."""
    a, status_a = _load(Path(path_a))
    b, status_b = _load(Path(path_b))
    if a is None or b is None:
        return "\n".join(f"{p}: {s}" for p, s in ((path_a, status_a), (path_b, status_b)))
    name_a, name_b = f"{a.target}/{a.version}", f"{b.target}/{b.version}"
    lines = [f"{'':<60} {name_a:>22} {name_b:>22}"]

    def row(label: str, va: Any, vb: Any) -> str:
        def cell(v: Any) -> str:
            return f"{v:.4g}" if isinstance(v, float) else ("-" if v is None else str(v))

        return f"  {label:<58} {cell(va):>22} {cell(vb):>22}"

    calibrated = next((x for x in (b, a) if calibration_figures(x.meta)), None)
    if calibrated is not None:
        other = a if calibrated is b else b
        cal = calibration_figures(calibrated.meta) or {}
        lines.append(f"session {cal['session']}: {_fit_words(cal, calibrated.output_unit)}")
        effect = session_effect(other, calibrated)
        if "missing" in effect:
            lines.append(
                f"  no rows of session {cal['session']} after its routine on disk (looked in "
                f"{', '.join(effect['missing'])})"
            )
        else:
            lines.append(
                f"on its rows after the routine ({effect['rows']} rows, {effect['labelled']} "
                f"labelled; {effect['file']}), {calibrated.output_unit} or share:"
            )
            va, vb = effect["versions"][a.version], effect["versions"][b.version]
            for key, words in (
                ("rmse_labels", "RMSE vs labels"),
                ("rmse_truth", "RMSE vs truth"),
                ("coverage_95", "95 % coverage"),
                ("valid", "share valid"),
            ):
                if va[key] is not None or vb[key] is not None:
                    lines.append(row(words, va[key], vb[key]))
    ha = dict(headline_metrics(a.meta["metrics"].get("evaluation"), a.target))
    hb = dict(headline_metrics(b.meta["metrics"].get("evaluation"), b.target))
    same_run = a.meta["metrics"].get("evaluation") == b.meta["metrics"].get("evaluation")
    lines.append(
        "evaluation of the training run (the same for both)"
        if same_run and ha
        else f"evaluation of the training runs ({a.output_unit} or share):"
    )
    lines += [row(k, ha.get(k), hb.get(k)) for k in dict.fromkeys([*ha, *hb])] or [
        "  not evaluated"
    ]
    ta, tb = a.meta["metrics"].get("training", {}), b.meta["metrics"].get("training", {})
    lines.append("training:")
    for key in ("noise_std", "train_rmse"):
        if key in ta or key in tb:
            lines.append(row(key, ta.get(key), tb.get(key)))
    for key in ("run", "n_train"):
        lines.append(row(key, a.meta["training"].get(key), b.meta["training"].get(key)))
    lines.append(row("gamma", a.meta["network"].get("gamma"), b.meta["network"].get("gamma")))
    if a.inputs == b.inputs:
        lines.append(f"inputs: identical ({', '.join(a.inputs)})")
    else:
        lines.append(f"inputs: {', '.join(a.inputs)} -> {', '.join(b.inputs)}")
    fa = set(a.meta["training"].get("training_files", {}).items())
    fb = set(b.meta["training"].get("training_files", {}).items())
    lines.append(
        "training files: identical"
        if fa == fb
        else f"training files: {len(fa - fb)} only in {name_a}, {len(fb - fa)} only in {name_b}"
    )
    ca, cb = flatten(a.meta.get("config", {})), flatten(b.meta.get("config", {}))
    diff = [k for k in sorted(set(ca) | set(cb)) if ca.get(k, "<absent>") != cb.get(k, "<absent>")]
    lines.append("config diff:" if diff else "config: identical")
    for k in diff:
        lines.append(f"  {k}: {ca.get(k, '<absent>')!r} -> {cb.get(k, '<absent>')!r}")
    return "\n".join(lines)


class ModelRefused(ValueError):
    """A version ``show`` or ``compare`` names fails its checks (``load_artifact``)."""


class ModelsSummary(TypedDict, total=False):
    """One ``make models``: the listing's rows (``None``: no models folder), or one version
    shown, or two compared, as text."""

    command: str
    models_dir: str
    rows: list[dict[str, Any]] | None
    text: str


def _refuse_damaged(*paths: Path) -> None:
    refused = [f"{p}: {status}" for p in paths if (status := _load(p)[1]) != "ok"]
    if refused:
        raise ModelRefused("; ".join(refused))


def run(cfg: DictConfig | Config) -> ModelsSummary:
    """List every version (``models.show`` and ``models.compare`` unset), show one
    (``models.show=<ref>``) or compare two (``models.compare=[<ref>,<ref>]``).

    Raises
    ------
    ModelRefused
        A version named fails its checks.
    """
    typed = validate_config(cfg)
    models_dir = Path(typed.paths.models)
    show, compare = typed.models.show, typed.models.compare
    if show is not None and compare is not None:
        raise ConfigError("models: show=<ref> or compare=[<ref>,<ref>], not both")
    if show is not None:
        path = resolve_ref(models_dir, show)
        _refuse_damaged(path)
        return {"command": "show", "models_dir": str(models_dir), "text": show_model(path)}
    if compare is not None:
        if len(compare) != 2:
            raise ConfigError(f"models.compare: two references, got {len(compare)}")
        path_a = resolve_ref(models_dir, compare[0])
        _refuse_damaged(path_a)
        path_b = resolve_ref(models_dir, compare[1], load_artifact(path_a).path)
        _refuse_damaged(path_b)
        text = compare_models(path_a, path_b)
        return {"command": "compare", "models_dir": str(models_dir), "text": text}
    rows = list_models(models_dir) if models_dir.is_dir() else None
    return {"command": "list", "models_dir": str(models_dir), "rows": rows}


def format_summary(summary: ModelsSummary) -> str:
    """The listing, or the version shown, or the two compared."""
    if summary["command"] != "list":
        return summary["text"]
    rows = summary.get("rows")
    if rows is None:
        return f"{summary['models_dir']}: no exported models (run `make export`)"
    return format_list(rows, summary["models_dir"])
