"""Export stage: a training run's networks become versioned artifacts ``models/<target>/<vN>/``.

``python -m pipeline.export`` (``make export``) takes the newest run under ``paths.outputs`` (or
``export.run=<name>``) and, for every target (or ``export.targets=[...]``), the network of
``export.fold`` (``deploy``), and writes the artifact of :mod:`rig.estimator.artifact`, verified
with the rig's own loader and published whole by :func:`pipeline.publish.publish_version` under the
target's lock. Version numbers are never reused; re-exporting the same files reuses the newest
version unless ``export.force=true``. See docs/artifacts.md.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from pipeline.config import Config, ExportConfig, validate_config
from pipeline.export.inputs import check_run_inputs
from pipeline.export.meta import build_meta, source_hashes
from pipeline.export.model_card import evaluation_of_run, render_card
from pipeline.export.onnx import write_onnx
from pipeline.files import errors_naming
from pipeline.progress import progress_bar
from pipeline.publish import REGISTRY, next_version, publish_version, record_issued, target_lock
from pipeline.runs import RunError, fold_dir, read_json, read_run, sha256_file, write_json
from pipeline.stage import ExportSummary
from rig.estimator.artifact import (
    CARD,
    MODEL_JSON,
    ONNX,
    WEIGHTS,
    ArtifactError,
    list_versions,
    load_artifact,
    write_manifest,
)
from rig.estimator.mlp import load_params, save_params

log = logging.getLogger(__name__)

__all__ = ["REGISTRY", "export_target", "find_run", "format_summary", "needs_run", "run"]


def find_run(outputs_dir: str | os.PathLike[str], run: str | None) -> Path:
    """The run folder: ``run`` (a name under ``outputs_dir`` or a path), else the newest run.

    The newest is the one whose ``run.json`` says it was ``created`` last (file time breaks
    ties and stands in when ``created`` is missing).

    Raises
    ------
    RunError
        If the run does not exist, or there is no run at all.
    """
    outputs_dir = Path(outputs_dir)
    if run is not None:
        for candidate in (outputs_dir / run, Path(run)):
            if (candidate / "run.json").is_file():
                return candidate
        raise RunError(f"{outputs_dir / run}: no training run there (no run.json)")
    runs = sorted(p.parent for p in outputs_dir.glob("*/run.json"))
    if not runs:
        raise RunError(f"{outputs_dir}: no training runs (run `make train` first)")

    def key(run_dir: Path) -> tuple[str, int]:
        created = read_json(run_dir / "run.json").get("created") or ""
        return str(created), (run_dir / "run.json").stat().st_mtime_ns

    return max(runs, key=key)


def _write_version(folder: Path, meta: dict[str, Any], params: dict[str, Any]) -> None:
    save_params(folder / WEIGHTS, params)
    write_json(folder / MODEL_JSON, meta)
    (folder / CARD).write_text(render_card(meta))
    names = [i["name"] for i in meta["inputs"]]
    props = {"target": meta["target"], "version": meta["version"], "unit": meta["output"]["unit"]}
    write_onnx(folder / ONNX, params, names, props)
    write_manifest(folder)


def _reusable(target_dir: Path, digest: str) -> tuple[Path | None, str | None]:
    """The newest version of ``target_dir`` if it was made from ``digest`` and loads as the rig
    would load it; else ``None``, with the reason when it was made so but is damaged."""
    versions = list_versions(target_dir)
    if not versions:
        return None, None
    newest = versions[-1][1]
    try:
        previous = read_json(newest / MODEL_JSON).get("source", {}).get("digest")
    except RunError:
        return None, None
    if previous != digest:
        return None, None
    try:
        load_artifact(newest)  # reuse only what the rig would load
    except ArtifactError as exc:
        return None, f"{newest.name} refused ({exc})"
    return newest, None


def export_target(
    run_dir: Path,
    info: dict[str, Any],
    target: str,
    models_dir: Path,
    reports_dir: Path,
    ec: ExportConfig,
) -> dict[str, Any]:
    """Export one target of a run; return ``{target, version, path, reused}``.

    Raises
    ------
    RunError
        If the fold has no network for the target.
    """
    fdir = fold_dir(run_dir, ec.fold)
    npz = fdir / f"{target}.npz"
    if not npz.is_file():
        raise RunError(f"{npz}: no trained network for target {target!r} in fold {ec.fold!r}")
    params = load_params(npz)
    if params["multi_output"] or len(params["b2"]) != 1:
        raise RunError(f"{npz}: a multi-output network; an artifact holds one target's network")
    record = read_json(fdir / f"{target}.json")
    metrics_path = reports_dir / run_dir.name / "metrics.json"
    evaluation, not_evaluated = evaluation_of_run(
        read_json(metrics_path) if metrics_path.is_file() else None,
        info.get("run", run_dir.name),
        sha256_file(run_dir / "run.json"),
    )
    source = source_hashes(run_dir, ec.fold, target, metrics_path, ec)
    target_dir = models_dir / target
    damaged: str | None = None
    with target_lock(target_dir):
        if not ec.force:
            newest, damaged = _reusable(target_dir, source["digest"])
            if damaged is not None:
                log.warning("%s: not reused, writing a new version: %s", target, damaged)
            if newest is not None:
                return {
                    "target": target,
                    "version": newest.name,
                    "path": str(newest),
                    "reused": True,
                }
        version = f"v{next_version(target_dir)}"
        meta = build_meta(
            run_dir, info, target, version, params, record, evaluation, metrics_path, source, ec,
            not_evaluated,
        )  # fmt: skip
        # The rig's own check, before anything is published; a full disk names the version.
        with errors_naming(target_dir / version):
            final = publish_version(
                target_dir, version, lambda tmp: _write_version(tmp, meta, params), load_artifact
            )
        record_issued(
            target_dir,
            {"version": version, "created": meta["created"], "run": meta["training"]["run"]},
        )
    out = {"target": target, "version": version, "path": str(final), "reused": False}
    if damaged is not None:
        out["replaced_damaged"] = damaged
    return out


def _run_targets(typed: Config) -> tuple[Path, dict[str, Any], list[str]]:
    """The run to export, its ``run.json``, and the targets asked for (checked)."""
    ec = typed.export
    run_dir = find_run(typed.paths.outputs, ec.run)
    info = read_run(run_dir)
    targets = list(ec.targets) if ec.targets is not None else list(info.get("targets", []))
    unknown = [t for t in targets if t not in info.get("targets", [])]
    if unknown:
        raise RunError(
            f"{run_dir / 'run.json'}: export.targets {unknown} were not trained "
            f"(the run has {info.get('targets')})"
        )
    if not targets:
        raise RunError(f"{run_dir / 'run.json'}: no targets to export")
    return run_dir, info, targets


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether some target has no version that export would reuse: none made from this run's
    files, or that one damaged (export then writes a new version)."""
    typed = validate_config(cfg)
    ec = typed.export
    if ec.force:
        return True
    try:
        run_dir, _, targets = _run_targets(typed)
    except RunError:
        return True
    metrics_path = Path(typed.paths.reports) / run_dir.name / "metrics.json"
    for target in targets:
        digest = source_hashes(run_dir, ec.fold, target, metrics_path, ec)["digest"]
        if _reusable(Path(typed.paths.models) / target, digest)[0] is None:
            return True
    return False


def run(cfg: DictConfig) -> ExportSummary:
    """Export the configured run's targets; return what was written or reused."""
    typed = validate_config(cfg)
    ec = typed.export
    run_dir, info, targets = _run_targets(typed)
    check_run_inputs(typed, run_dir, info, targets)
    models = []
    bar = progress_bar(len(targets), desc="export", unit="target", disable=len(targets) < 2)
    for target in targets:
        models.append(
            export_target(
                run_dir, info, target, Path(typed.paths.models), Path(typed.paths.reports), ec
            )
        )
        bar.update()
    bar.close()
    return {"run": info.get("run", run_dir.name), "run_dir": str(run_dir), "fold": ec.fold,
            "models": models}  # fmt: skip


def format_summary(summary: ExportSummary) -> str:
    """What was exported, one line per target."""
    lines = [f"export of run {summary['run']} (fold {summary['fold']}):"]
    for m in summary["models"]:
        state = "up to date, reused" if m["reused"] else "written"
        if m.get("replaced_damaged"):
            state += f"; the same export {m['replaced_damaged']}"
        lines.append(f"  {m['target']:<18} {m['version']:<5} {m['path']}  ({state})")
    return "\n".join(lines)
