"""Calibrate stage: adapt the deployed models to one session from its calibration routine.

``python -m pipeline.calibrate session=<name> labels=camera|none`` (``make calibrate``) reads
the rows of the session's routine (``rig.session_calibration.ROUTINE_PHASES``: the first rest
and the close/release that ``protocol.calibrate=true`` puts at the start of a session), runs
the newest model of every target on them, and writes for each target a session-adapted
artifact ``models/<target>/v<N>-<session>-<labels>/``: the base version's files with a
``session_calibration`` block in ``model.json`` (the posterior of the session's error curve,
the base version, the session, the labels) and a new manifest. ``LiveEstimator.load``
loads it as any version; the base version stays as it was, and ``latest`` still names it.

The rows come from the session's processed file (made from ``data/raw/<name>.mcap`` by
extract and align, run here first when it is missing or older than the recording); nothing
after the routine is read. A routine that is missing, cut short, stalled or (camera labels)
mostly occluded is refused with the session named and nothing is written: the uncalibrated
models stay in use. With ``live.enabled`` the adapted models' estimates on the routine, its
camera labels and each fit go out to Foxglove (:mod:`pipeline.live.routine`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from pipeline.capture.protocols import CALIBRATE_HOLD_S, CALIBRATE_REST_S
from pipeline.cli import run_cli, user_errors
from pipeline.config import Config, validate_config
from pipeline.dataset import processed_path
from pipeline.files import raw_path, write_json
from pipeline.live import live_view
from pipeline.publish import publish_version
from pipeline.stage import CalibrateSummary
from rig.artifact import MODEL_JSON, list_versions, sha256_file, write_manifest
from rig.estimator import Estimate, LiveEstimator
from rig.session_calibration import ROUTINE_PHASES, fit_session, known_values, stall_reason

log = logging.getLogger(__name__)

#: The inputs ``LiveEstimator.estimate`` takes by position.
SEED = ("flexor_mm", "extensor_mm", "intensity_ratio")
#: Share of the routine's frames with camera labels below which the camera routine is refused.
MIN_LABELLED_FRACTION = 0.5


class CalibrateError(ValueError):
    """A routine that cannot calibrate the session; the message names the session."""


def routine_rows(df: pd.DataFrame, session: str, routine_s: float | None = None) -> pd.DataFrame:
    """The routine's rows of a processed session, checked; raises :class:`CalibrateError`."""
    phase = df["phase"].astype(str)
    if not (phase == ROUTINE_PHASES[1]).any():
        raise CalibrateError(
            f"{session}: the recording has no calibration routine (phase {ROUTINE_PHASES[1]}); "
            "capture it with protocol.calibrate=true"
        )
    rows = df[phase.isin(ROUTINE_PHASES)].reset_index(drop=True)
    cal = rows[rows["phase"].astype(str) == ROUTINE_PHASES[1]]
    after = df[~phase.isin(ROUTINE_PHASES)]
    if after.empty or float(after["t_s"].min()) < float(cal["t_s"].max()):
        raise CalibrateError(
            f"{session}: the calibration routine was interrupted (the session ends inside it)"
        )
    if routine_s is not None:
        span = float(cal["t_s"].max() - cal["t_s"].min())
        expected = routine_s - CALIBRATE_REST_S - CALIBRATE_HOLD_S
        if span < 0.8 * expected:
            raise CalibrateError(
                f"{session}: the calibration routine lasted {span:.1f} s of its {expected:.1f} s"
            )
    return rows


def check_travel(rows: pd.DataFrame, session: str, top_deg: float) -> None:
    """Refuse a routine whose flexor did not get near the commanded top (a stall)."""
    reason = stall_reason(float(np.nanmax(rows["flexor_mm"].to_numpy(np.float64))), top_deg)
    if reason is not None:
        raise CalibrateError(f"{session}: {reason}")


def check_labels(rows: pd.DataFrame, session: str) -> None:
    """Refuse a camera routine with most of its frames unlabelled (markers occluded)."""
    cal = rows[rows["phase"].astype(str) == ROUTINE_PHASES[1]]
    share = float(cal["label_ok"].astype(bool).mean()) if len(cal) else 0.0
    if share < MIN_LABELLED_FRACTION:
        raise CalibrateError(
            f"{session}: only {share:.0%} of the routine's frames have camera labels "
            f"(markers occluded); at least {MIN_LABELLED_FRACTION:.0%} are needed, "
            "or calibrate with labels=none"
        )


def base_versions(models_dir: Path) -> dict[str, Path]:
    """The newest base version of every target under ``models_dir``."""
    out = {}
    for target_dir in sorted(p for p in models_dir.iterdir() if p.is_dir()):
        versions = list_versions(target_dir)
        if versions:
            out[target_dir.name] = versions[-1][1]
    return out


def estimate_rows(est: LiveEstimator, rows: pd.DataFrame) -> Estimate:
    """The estimator on every row of a processed table (its inputs taken by name)."""
    return est.estimate(**{name: rows[name].to_numpy(np.float64) for name in {*est.inputs, *SEED}})


def fit_target(
    est: LiveEstimator, rows: pd.DataFrame, labels: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The session fit of one target, and a few figures of it for the summary."""
    prior = est.session_prior
    if prior is None:
        raise CalibrateError(
            f"{est.target} {est.version}: the model records no session prior "
            "(train it on sessions captured with protocol.calibrate=true)"
        )
    value = np.asarray(estimate_rows(est, rows).value, np.float64)
    camera = rows[est.target].to_numpy(np.float64).copy()
    camera[~rows["label_ok"].astype(bool).to_numpy()] = np.nan
    known = known_values(est.target, rows["phase"].to_numpy(), labels, camera)
    direction = rows["direction"].to_numpy(np.float64) if "direction" in rows else 0.0
    fit = fit_session(value, known, prior, labels, direction)
    shift, _ = fit.apply(np.asarray(fit.knots), 0.0)
    return fit.to_json(), {
        "shift_at_knots": [round(float(v), 3) for v in shift - np.asarray(fit.knots)],
        "bins": fit.n_bins,
    }


def write_adapted(
    base: Path, session: str, labels: str, fit: dict[str, Any], routine: dict[str, Any]
) -> Path:
    """Publish ``base``'s files with the fit as ``<target>/<base>-<session>-<labels>/``, sealed
    anew; an earlier calibration of that name is replaced whole (:func:`publish_version`)."""
    name = f"{base.name}-{session}-{labels}"

    def write(tmp: Path) -> None:
        for f in base.iterdir():
            if f.name != "manifest.json":
                shutil.copy2(f, tmp / f.name)
        meta = json.loads((tmp / MODEL_JSON).read_text())
        meta["version"] = name
        meta["session_calibration"] = {
            "session": session,
            "labels": labels,
            "base_version": base.name,
            "base_manifest_sha256": sha256_file(base / "manifest.json"),
            "fit": fit,
            "routine": routine,
        }
        write_json(tmp / MODEL_JSON, meta)
        with (tmp / "card.md").open("a") as card:
            card.write(
                f"\n## Session calibration\n\nAdapted to session `{session}` from `{base.name}` "
                f"on its calibration routine (labels: {labels}): the base estimate `m` plus the "
                "session's curve over `m` and the loading direction, its std the posterior "
                "predictive (`rig.session_calibration`). The ONNX graph is the base network's.\n"
            )
        write_manifest(tmp)

    # Verified as the rig will load it, before it is published.
    return publish_version(base.parent, name, write, LiveEstimator.load, replace=True)


def ensure_processed(cfg: Config, session: str) -> Path:
    """The session's processed file, made by extract and align first when missing or stale."""
    from pipeline import align, extract

    raw = raw_path(cfg, session)
    out = processed_path(cfg.paths.processed, session)
    if not raw.exists():
        if out.exists():  # processed elsewhere: its recording is not here
            return out
        raise CalibrateError(f"{session}: no recording {raw} and no processed file {out}")
    sub = dataclasses.replace(cfg, session=session, overwrite=True)
    if extract.needs_run(cfg, session):
        extract.run(sub)
    if align.needs_run(cfg, session):
        align.run(sub)
    return out


def calibrate_session(cfg: Config, session: str, labels: str, view: Any = None) -> dict[str, Any]:
    """Fit and write the session-adapted artifact of every target; return the summary (and
    show each adapted model on the routine in the live ``view``, if given)."""
    t0 = time.perf_counter()
    path = ensure_processed(cfg, session)
    df = pd.read_parquet(path)
    rows = routine_rows(df, session, cfg.protocol.calibrate_s)
    check_travel(rows, session, float(cfg.rig.finger.total_angle_deg[1]))
    if labels == "camera":
        check_labels(rows, session)
    bases = base_versions(Path(cfg.paths.models))
    if not bases:
        raise CalibrateError(f"{cfg.paths.models}: no exported models (run `make export`)")
    routine = {
        "rows": len(rows),
        "t_s": [float(rows["t_s"].min()), float(rows["t_s"].max())],
        "processed_file": str(path),
    }
    out: dict[str, Any] = {"session": session, "labels": labels, "targets": {}}
    for target, base in bases.items():
        est = LiveEstimator.load(base)
        fit, figures = fit_target(est, rows, labels)
        dest = write_adapted(base, session, labels, fit, routine)
        out["targets"][target] = {"base": base.name, "path": str(dest), **figures}
        if view is not None:
            from pipeline.live import routine as live_routine

            adapted = estimate_rows(LiveEstimator.load(dest), rows)
            live_routine.show_estimates(view, est.target, adapted, rows)
            live_routine.show_fit(view, est.target, figures, rows)
    if view is not None:
        from pipeline.live.routine import show_labels

        show_labels(view, rows)
    out["rows"] = len(rows)
    out["compute_s"] = round(time.perf_counter() - t0, 3)
    return out


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether some target lacks an adapted version of its newest base for ``cfg.session`` and
    ``cfg.labels``."""
    typed = validate_config(cfg)
    bases = base_versions(Path(typed.paths.models))
    name = f"{typed.session}-{typed.labels}"
    return any(not (b.parent / f"{b.name}-{name}").exists() for b in bases.values())


def format_summary(summary: CalibrateSummary) -> str:
    lines = [
        f"calibrate {summary['session']} (labels: {summary['labels']}): "
        f"{summary['rows']} routine rows, {summary['compute_s']:.2f} s"
    ]
    for target, t in summary["targets"].items():
        lines.append(
            f"  {target:<16} {t['base']} -> {Path(t['path']).name}  ({t['bins']} bins) "
            f"shift at the knots {t['shift_at_knots']}"
        )
    return "\n".join(lines)


def run(cfg: DictConfig | Config) -> CalibrateSummary:
    """Calibrate ``cfg.session`` with ``cfg.labels``."""
    typed = validate_config(cfg)
    if not typed.session:
        raise CalibrateError("calibrate: name the session (session=<name>)")
    with live_view(typed, name=f"fibercal calibrate {typed.session}", kind="calibrate") as view:
        return calibrate_session(typed, typed.session, typed.labels, view)


@hydra.main(config_path="../configs", config_name="config", version_base=None)
@user_errors
def main(cfg: DictConfig) -> None:
    print(format_summary(run(cfg)))


if __name__ == "__main__":
    run_cli(main)
