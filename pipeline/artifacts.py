"""``make models``: list, inspect and compare the exported model versions.

::

    python -m pipeline.artifacts                      # every target and version, verified
    python -m pipeline.artifacts show theta_total_deg/v2
    python -m pipeline.artifacts compare theta_total_deg/v1 v2

A model reference is ``<target>`` (its latest version), ``<target>/latest``, ``<target>/<vN>``
or a path to a version folder; in ``compare`` a bare ``vN`` second reference means the same
target as the first. Every version shown is verified with :func:`rig.artifact.load_artifact`;
one that fails is listed with the reason instead of its figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pipeline.export.model_card import headline_metrics
from rig.artifact import MANIFEST, Artifact, ArtifactError, list_versions, load_artifact
from rig.controllers.grasp.tactile_fit import TARGET as TACTILE_TARGET
from rig.controllers.grasp.tactile_fit import load_tactile_fit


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


def list_models(models_dir: str | Path) -> list[dict[str, Any]]:
    """One row per version: target, version, status, created, run, rows, headline figures."""
    rows = []
    models_dir = Path(models_dir)
    for target_dir in sorted(p for p in models_dir.iterdir() if p.is_dir()):
        if target_dir.name == TACTILE_TARGET:
            rows += _tactile_rows(target_dir)
            continue
        for _, path in list_versions(target_dir):
            art, status = _load(path)
            row: dict[str, Any] = {"target": target_dir.name, "version": path.name}
            row["status"] = status
            if art is not None:
                meta = art.meta
                row.update(
                    created=meta.get("created", ""),
                    run=meta["training"].get("run", ""),
                    n_train=meta["training"].get("n_train"),
                    headline=headline_metrics(meta["metrics"].get("evaluation"), art.target, 3),
                    unit=art.output_unit,
                )
            rows.append(row)
    return rows


def _tactile_rows(target_dir: Path) -> list[dict[str, Any]]:
    """The tactile pad's tilt fits (``make tactile-calibrate``): no network, a line."""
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
    """The listing as text."""
    if not rows:
        return f"{models_dir}: no exported models (run `make export`)"
    lines = [f"models in {models_dir}:"]
    last_target = None
    for row in rows:
        if row["target"] != last_target:
            lines.append(f"  {row['target']}")
            last_target = row["target"]
        if row["status"] != "ok":
            lines.append(f"    {row['version']:<5} {row['status']}")
            continue
        if "line" in row:
            lines.append(f"    {row['version']:<5} {row['line']}")
            continue
        figures = ", ".join(f"{k} {v:.3g}" for k, v in row["headline"]) or "not evaluated"
        lines.append(
            f"    {row['version']:<5} {row['created']:<25} run {row['run']}, "
            f"{row['n_train']} rows; {figures} ({row['unit']})"
        )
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
        "  metrics:",
    ]
    figures = headline_metrics(meta["metrics"].get("evaluation"), art.target, limit=50)
    lines += [f"    {k:<30} {v:.4g}" for k, v in figures] or ["    not evaluated"]
    noise = meta["metrics"].get("training", {}).get("noise_std")
    if isinstance(noise, float):
        lines.append(f"    {'training noise std':<30} {noise:.4g}")
    lines.append(f"  card: {art.path / 'card.md'}")
    return "\n".join(lines)


def flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts as ``{"a.b.c": value}`` (lists stay values)."""
    if not isinstance(node, dict):
        return {prefix: node}
    out: dict[str, Any] = {}
    for k, v in node.items():
        out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def compare_models(path_a: str | Path, path_b: str | Path) -> str:
    """Two versions side by side: headline and training figures, then the config diff."""
    a, status_a = _load(Path(path_a))
    b, status_b = _load(Path(path_b))
    if a is None or b is None:
        return "\n".join(f"{p}: {s}" for p, s in ((path_a, status_a), (path_b, status_b)))
    name_a, name_b = f"{a.target}/{a.version}", f"{b.target}/{b.version}"
    lines = [f"{'':<32} {name_a:>22} {name_b:>22}"]

    def row(label: str, va: Any, vb: Any) -> str:
        def cell(v: Any) -> str:
            return f"{v:.4g}" if isinstance(v, float) else ("-" if v is None else str(v))

        return f"  {label:<30} {cell(va):>22} {cell(vb):>22}"

    ha = dict(headline_metrics(a.meta["metrics"].get("evaluation"), a.target, limit=50))
    hb = dict(headline_metrics(b.meta["metrics"].get("evaluation"), b.target, limit=50))
    lines.append("metrics:")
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


def _default_models_dir() -> str:
    from pipeline.config import compose

    return str(compose().paths.models)


def main(argv: list[str] | None = None) -> int:
    """``python -m pipeline.artifacts [list | show REF | compare REF REF] [--models-dir DIR]``."""
    ap = argparse.ArgumentParser(prog="make models", description=__doc__.split("\n")[0])
    ap.add_argument("--models-dir", default=None, help="default: paths.models of the config")
    sub = ap.add_subparsers(dest="command")
    sub.add_parser("list", help="every target and version (the default)")
    show = sub.add_parser("show", help="one version in detail")
    show.add_argument("ref")
    cmp_ = sub.add_parser("compare", help="two versions side by side")
    cmp_.add_argument("ref_a")
    cmp_.add_argument("ref_b")
    args = ap.parse_args(argv)
    models_dir = Path(args.models_dir or _default_models_dir())
    if args.command in (None, "list"):
        if not models_dir.is_dir():
            print(f"{models_dir}: no exported models (run `make export`)")
            return 0
        print(format_list(list_models(models_dir), models_dir))
        return 0
    if args.command == "show":
        text = show_model(resolve_ref(models_dir, args.ref))
    else:
        path_a = resolve_ref(models_dir, args.ref_a)
        try:
            like = load_artifact(path_a).path
        except ArtifactError:
            like = None
        text = compare_models(path_a, resolve_ref(models_dir, args.ref_b, like))
    print(text)
    return 1 if "REFUSED" in text else 0


if __name__ == "__main__":
    sys.exit(main())
