"""Calibrate stage: adapt the deployed models to one session from its calibration routine.

``python -m pipeline.calibrate session=<name> labels=camera|none|touch`` (``make calibrate``)
runs every target's newest model on the routine's rows (from the processed file, or the routine
alone read from the recording, :func:`routine_table`) and publishes per target
``models/<target>/v<N>-<session>-<labels>/``; a routine that is missing, short, stalled or
occluded is refused and nothing is written. The touch routine: :mod:`pipeline.calibrate.touch`;
the report: :mod:`pipeline.calibrate.report`. See docs/session_calibration.md.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from pipeline.calibrate.report import REPORT, out_dir, render_report
from pipeline.capture.protocols import CALIBRATE_HOLD_S, CALIBRATE_REST_S
from pipeline.config import Config, validate_config
from pipeline.dataset import processed_path
from pipeline.evaluate.metrics import Z95
from pipeline.export.onnx import write_calibrated_onnx
from pipeline.files import (
    clear_leftovers,
    exclusive_lock,
    is_stale,
    raw_path,
    whole_folder,
    write_json,
)
from pipeline.live import live_view
from pipeline.publish import publish_version
from pipeline.stage import CalibrateSummary
from pipeline.validation import checked_frame, model_inputs, read_checked
from rig.estimator import Estimate, LiveEstimator
from rig.estimator.artifact import (
    MODEL_JSON,
    calibrated_name,
    list_versions,
    sha256_file,
    write_manifest,
)
from rig.estimator.session_calibration import (
    ROUTINE_PHASES,
    fit_session,
    known_values,
    stall_reason,
)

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
    # Everything the estimate reads (a session fit: the direction); a column the table lacks
    # leaves that input missing, which the estimate reports.
    names = [n for n in dict.fromkeys([*est.reads, *SEED]) if n in rows]
    return est.estimate(**{name: rows[name].to_numpy(np.float64) for name in names})


def fit_target(
    est: LiveEstimator, rows: pd.DataFrame, labels: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The session fit of one target, and the figures of it for the summary
    (:func:`fit_figures`)."""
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
    direction = (
        rows["direction"].to_numpy(np.float64) if "direction" in rows else np.zeros(len(rows))
    )
    fit = fit_session(value, known, prior, labels, direction)
    return fit.to_json(), fit_figures(est, rows, value, known, direction, fit)


#: Folds of the routine's bins for the held-out coverage: every fifth bin along the range.
HELD_OUT_FOLDS = 5


def unit(target: str) -> str:
    """The unit a target's name carries (``_deg``, ``_n``)."""
    return "deg" if target.endswith("_deg") else "N" if target.endswith("_n") else ""


def fit_figures(
    est: LiveEstimator,
    rows: pd.DataFrame,
    value: np.ndarray,
    known: np.ndarray,
    direction: np.ndarray,
    fit: Any,
) -> dict[str, Any]:
    """How well the fit describes the routine: the curve at its knots, the rms residual of the
    calibrated estimate on the routine's known rows (and the base's), and the share of known
    rows inside the 95 % interval of a fit made without their bins (``HELD_OUT_FOLDS`` folds
    of the bins along the range). ``none`` knows only the rest: one pose, nothing to hold out.
    """
    prior = est.session_prior
    assert prior is not None
    shift, _ = fit.apply(np.asarray(fit.knots), 0.0)
    ok = np.isfinite(value) & np.isfinite(known)
    # Adapted here on a copy of its own: the caller's estimator stays as it was given
    # (evaluate scores the same base uncalibrated and in every mode).
    est = LiveEstimator(
        est.artifact, range_margin_fraction=est.range_margin_fraction,
        std_widen_per_unit=est.std_widen_per_unit, stale_after_s=est.stale_after_s,
    )  # fmt: skip
    est.adapt(fit)
    calibrated = np.asarray(estimate_rows(est, rows).value, np.float64)

    def rms(e: np.ndarray) -> float | None:
        return round(float(np.sqrt(np.mean(e * e))), 4) if e.size else None

    figures: dict[str, Any] = {
        "unit": unit(est.target),
        "knots": [round(float(k), 3) for k in fit.knots],
        "shift_at_knots": [round(float(v), 3) for v in shift - np.asarray(fit.knots)],
        "bins": fit.n_bins,
        "known_rows": int(ok.sum()),
        # The session's own range of the target, as the routine saw it: a calibrated estimate
        # inside it is not beyond its labels, whatever the training sessions reached.
        "label_range": [round(float(known[ok].min()), 4), round(float(known[ok].max()), 4)]
        if ok.any()
        else None,
        # And where its inputs went on those rows: the calibrated estimate was checked against
        # labels there, so an input inside it is not beyond the training (rig.estimator).
        "input_range": input_range(rows, est.inputs, ok),
        "routine_rms": rms(calibrated[ok] - known[ok]),
        "base_routine_rms": rms(value[ok] - known[ok]),
        "held_out_coverage": None,
        "held_out_rows": 0,
    }
    if fit.labels == "none":
        rest = float(shift[0] - fit.knots[0])
        figures["identified"] = (
            f"the rest pose only: {int(ok.sum())} rows at rest moved the estimate there by "
            f"{rest:+.3f} {figures['unit']}; the rest of the range follows the prior"
        )
        return figures
    # The bins the fit sees (prediction and direction), numbered along the range.
    key = np.floor(value / max(prior.bin_width, 1e-12)) * 3 + np.sign(direction) + 1
    bins = np.unique(key[ok])
    fold = np.full(key.shape, -1)
    fold[ok] = np.searchsorted(bins, key[ok]) % HELD_OUT_FOLDS
    inside, n_held = 0, 0
    for k in range(HELD_OUT_FOLDS):
        held = fold == k
        if not held.any() or held.sum() == ok.sum():
            continue
        train = np.where(held, np.nan, known)
        est.adapt(fit_session(value, train, prior, fit.labels, direction))
        e = estimate_rows(est, rows[held])
        err = np.asarray(e.value, np.float64) - known[held]
        inside += int(np.sum(np.abs(err) <= Z95 * np.asarray(e.std, np.float64)))
        n_held += int(held.sum())
    est.adapt(fit)
    if n_held:
        figures["held_out_coverage"] = round(inside / n_held, 3)
        figures["held_out_rows"] = n_held
    return figures


def input_range(
    rows: pd.DataFrame, inputs: list[str], ok: np.ndarray
) -> dict[str, list[float]] | None:
    """Each of ``inputs``' ``[min, max]`` over the labelled rows ``ok`` of the routine (the
    inputs with a finite value on every such row), or None with no labelled row."""
    if not ok.any():
        return None
    out = {}
    for name in inputs:
        if name in rows.columns:
            v = rows[name].to_numpy(np.float64)[ok]
            if np.isfinite(v).all():
                out[name] = [round(float(v.min()), 4), round(float(v.max()), 4)]
    return out


def checked_ranges(figures: dict[str, Any] | None) -> dict[str, Any]:
    """What a calibrated version is checked against besides its training (rig.estimator): the
    routine's ``label_range`` and ``input_range`` from the fit's ``figures``, as
    ``model.json``'s ``session_calibration`` records them."""
    return {key: (figures or {}).get(key) for key in ("label_range", "input_range")}


def write_adapted(
    base: Path,
    session: str,
    labels: str,
    fit: dict[str, Any],
    routine: dict[str, Any],
    figures: dict[str, Any] | None = None,
) -> Path:
    """Publish ``base``'s files with the fit (and the ``figures`` of it ``make models`` shows)
    as ``<target>/<base>-<session>-<labels>/``, sealed anew; an earlier calibration of that
    name is replaced whole (:func:`publish_version`)."""
    name = calibrated_name(base.name, session, labels)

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
            **checked_ranges(figures),
            **({"figures": figures} if figures is not None else {}),
        }
        write_json(tmp / MODEL_JSON, meta)
        onnx_note = write_calibrated_onnx(tmp, fit)  # the session curve in model.onnx too
        with (tmp / "card.md").open("a") as card:
            card.write(
                f"\n## Session calibration\n\nAdapted to session `{session}` from `{base.name}` "
                f"on its calibration routine (labels: {labels}): the base estimate `m` plus the "
                "session's curve over `m` and the loading direction, its std the posterior "
                f"predictive (`rig.estimator.session_calibration`). {onnx_note}\n"
            )
        write_manifest(tmp)

    # Verified as the rig will load it, before it is published.
    return publish_version(base.parent, name, write, LiveEstimator.load, replace=True)


def recorded_phases(recording: Path) -> list[tuple[str, int]]:
    """The protocol phases a recording holds, ``(name, host_time_ns)`` in time order, from its
    phase messages alone: through the file's chunk index where it has one (a finished
    recording; only the chunks holding a phase are read), else in one pass without the
    images."""
    from mcap.reader import make_reader

    from pipeline.recording.reader import RecordingScan
    from pipeline.recording.records import TOPIC_PHASE

    with open(recording, "rb") as fh:
        try:
            reader = make_reader(fh)
            summary = reader.get_summary()
        except Exception:  # no summary or a damaged one: read it through
            summary = None
        if summary is not None and summary.chunk_indexes:
            found = []
            for _, _, m in reader.iter_messages(topics=[TOPIC_PHASE]):
                row = json.loads(m.data)
                found.append((str(row.get("name")), int(row.get("host_time_ns", m.log_time))))
            return sorted(found, key=lambda p: p[1])
    scan = RecordingScan(recording, images=False, tables={TOPIC_PHASE})
    for _ in scan:
        pass
    phases = scan.recording.phases
    if "name" not in phases:
        return []
    return sorted(
        zip(
            phases["name"].astype(str),
            phases["host_time_ns"].astype(np.int64).tolist(),
            strict=False,
        ),
        key=lambda p: p[1],
    )


#: Frames detected past the routine's end (the host receives a frame after its exposure), s.
ROUTINE_END_MARGIN_S = 1.0


def require_routine(recording: Path, session: str) -> int | None:
    """Refuse a recording without the calibration routine before anything is extracted from
    it (:func:`recorded_phases`: the images are not read). Returns the host time up to which
    the routine's frames reach the host (the next phase's start and a margin), or None when
    nothing follows the routine in the recording."""
    from pipeline.recording.records import RecordingError

    try:
        phases = recorded_phases(recording)
    except (RecordingError, json.JSONDecodeError, OSError) as exc:
        raise CalibrateError(f"{session}: {recording}: {exc}") from exc
    names = [n for n, _ in phases]
    touches = [i for i, n in enumerate(names) if n.startswith("touch[")]
    if ROUTINE_PHASES[1] not in names and not touches:
        raise CalibrateError(
            f"{session}: the recording {recording} has no calibration routine (phase "
            f"{ROUTINE_PHASES[1]}); record it with protocol.calibrate=true (make session does)"
        )
    # The routine's last phase: the close and release, or the touch routine's last touch.
    last = touches[-1] if touches else names.index(ROUTINE_PHASES[1])
    after = phases[last + 1 :]
    if not after:
        return None
    return after[0][1] + int(ROUTINE_END_MARGIN_S * 1e9)


def routine_table(cfg: Config, recording: Path, name: str, labels: str) -> dict[str, Any]:
    """A recording's routine extracted and aligned in memory, in one pass over the file: with
    ``camera`` the frames up to the routine's end go to the marker detector as they are read
    (:func:`pipeline.extract.label_recording`, with extract's checks); with ``none`` no image
    is decoded. A recording without the routine is refused before anything is read of it.
    Returns the processed rows, the markers table and what align reports."""
    from pipeline.align import align_recording
    from pipeline.extract import label_recording

    until_ns = require_routine(recording, name)
    markers, rec = label_recording(
        cfg, recording, name, images=labels == "camera", until_ns=until_ns, progress=False
    )
    aligned = align_recording(rec, markers, cfg, name)
    return {"rows": aligned.rows, "markers": markers, "aligned": aligned, "recording": rec}


def recorded_routine(
    cfg: Config, recording: Path, session: str, labels: str, table_name: str | None = None
) -> tuple[dict[str, Any], pd.DataFrame]:
    """The routine's rows of recording ``recording`` (:func:`routine_table`, its rows named
    ``table_name``, default ``session``), through the door a processed file meets (NaN,
    ranges, the models' columns) and the routine's checks (:func:`checked_routine`). Returns
    the table and the checked rows."""
    from pipeline.align import AlignError
    from pipeline.extract import ExtractError

    try:
        table = routine_table(cfg, recording, table_name or session, labels)
    except (ExtractError, AlignError) as exc:
        raise CalibrateError(str(exc)) from exc
    checked = checked_frame(
        table["rows"], f"{recording} (aligned in memory)", cfg, session=session,
        columns=routine_columns(cfg, labels),
    )  # fmt: skip
    return table, checked_routine(cfg, checked, session, labels)


def routine_columns(cfg: Config, labels: str) -> dict[str, str]:
    """The columns a routine's table must have, with what needs each: the models' inputs, and
    with ``touch`` the stage's position and the fingertip load that find the contacts."""
    needed = model_inputs(cfg.paths.models)
    if labels == "touch":
        needed = {**needed, "stage_mm": "labels=touch", "force_n": "labels=touch"}
    return needed


def checked_routine(cfg: Config, df: pd.DataFrame, session: str, labels: str) -> pd.DataFrame:
    """The routine's rows of a processed session, refused (:class:`CalibrateError`) when
    missing, cut short, stalled or (camera labels) mostly occluded; with ``touch`` the touch
    routine's (:func:`pipeline.calibrate.touch.touch_routine_rows`)."""
    if labels == "touch":
        from pipeline.calibrate.touch import touch_routine_rows
        from rig.touch_calibration import TouchError

        try:
            return touch_routine_rows(df, session)
        except TouchError as exc:
            raise CalibrateError(str(exc)) from exc
    rows = routine_rows(df, session, cfg.protocol.calibrate_s)
    check_travel(rows, session, float(cfg.rig.finger.total_angle_deg[1]))
    if labels == "camera":
        check_labels(rows, session)
    return rows


@dataclasses.dataclass
class TargetFit:
    """One target's session fit before it is written: its base version and the figures."""

    target: str
    base: Path
    estimator: LiveEstimator
    fit: dict[str, Any]
    figures: dict[str, Any]


def fit_bank(cfg: Config, rows: pd.DataFrame, labels: str) -> list[TargetFit]:
    """The session fit of every target's newest base version on the routine's ``rows``;
    nothing is written."""
    bases = base_versions(Path(cfg.paths.models))
    if not bases:
        raise CalibrateError(f"{cfg.paths.models}: no exported models (run `make export`)")
    out = []
    for target, base in bases.items():
        est = LiveEstimator.load(base)
        fit, figures = fit_target(est, rows, labels)
        out.append(TargetFit(target, base, est, fit, figures))
    return out


def touch_bank(
    cfg: Config, rows: pd.DataFrame, session: str
) -> tuple[list[TargetFit], dict[str, Any]]:
    """``labels=touch``: every target's fit from the touch routine's ``rows``
    (:mod:`pipeline.calibrate.touch`) and the mounting found; nothing is written."""
    from pipeline.calibrate.touch import fit_touch_bank
    from rig.touch_calibration import TouchError

    bases = base_versions(Path(cfg.paths.models))
    if not bases:
        raise CalibrateError(f"{cfg.paths.models}: no exported models (run `make export`)")
    try:
        touched, mount = fit_touch_bank(cfg, rows, session, bases)
    except TouchError as exc:
        raise CalibrateError(str(exc)) from exc
    return [TargetFit(*f) for f in touched], mount


def write_bank(
    fits: list[TargetFit], session: str, labels: str, routine: dict[str, Any]
) -> dict[str, dict[str, Any]]:
    """Write every target's adapted version; per target its base, the version folder written,
    its manifest's SHA-256 and the fit's figures."""
    out = {}
    for f in fits:
        dest = write_adapted(f.base, session, labels, f.fit, routine, f.figures)
        out[f.target] = {
            "base": f.base.name,
            "version": dest.name,
            "path": str(dest),
            "manifest_sha256": sha256_file(dest / "manifest.json"),
            **f.figures,
        }
    return out


def session_routine(cfg: Config, session: str, labels: str) -> tuple[pd.DataFrame, str]:
    """The routine's checked rows of ``session``, and where they come from: its processed file
    when that is newer than its recording (or there is no recording), else the recording's
    routine alone, extracted and aligned in memory (:func:`recorded_routine`; nothing is
    written and nothing after the routine is detected)."""
    raw = raw_path(cfg, session)
    path = processed_path(cfg.paths.processed, session)
    if path.exists() and (not raw.exists() or not is_stale(path, [raw])):
        # One line naming the session, file, row and column for a table the rig cannot have
        # made (a missing column, NaN readings, no rows, labels outside the joint stops).
        table = read_checked(path, cfg, session=session, columns=routine_columns(cfg, labels))
        return checked_routine(cfg, table, session, labels), str(path)
    if not raw.exists():
        raise CalibrateError(f"{session}: no recording {raw} and no processed file {path}")
    return recorded_routine(cfg, raw, session, labels)[1], str(raw)


def calibrate_session(cfg: Config, session: str, labels: str, view: Any = None) -> dict[str, Any]:
    """Fit and write the session-adapted artifact of every target; return the summary (and
    show each adapted model on the routine in the live ``view``, if given)."""
    t0 = time.perf_counter()
    rows, source = session_routine(cfg, session, labels)
    routine = {
        "rows": len(rows),
        "t_s": [float(rows["t_s"].min()), float(rows["t_s"].max())],
        ("processed_file" if source.endswith(".parquet") else "recording"): source,
    }
    if labels == "touch":
        fits, routine["mounting"] = touch_bank(cfg, rows, session)
    else:
        fits = fit_bank(cfg, rows, labels)
    out: dict[str, Any] = {"session": session, "labels": labels, "routine": routine}
    out["targets"] = write_bank(fits, session, labels, routine)
    if view is not None:
        from pipeline.live import routine as live_routine

        for f in fits:
            adapted = estimate_rows(LiveEstimator.load(out["targets"][f.target]["path"]), rows)
            live_routine.show_estimates(view, f.target, adapted, rows)
            live_routine.show_fit(view, f.target, f.figures, rows)
        live_routine.show_labels(view, rows)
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


def format_targets(targets: dict[str, dict[str, Any]], labels: str) -> list[str]:
    """Per target: base -> calibrated version, the curve at its knots and the fit's figures."""
    lines = []
    for target, t in targets.items():
        u = t.get("unit", "")
        knots = t.get("knots") or []
        span = f"{knots[0]:g}-{knots[-1]:g} {u}" if knots else "?"
        lines.append(
            f"  {target:<16} {t['base']} -> {t['version']}  sha256 {t['manifest_sha256'][:12]}"
        )
        shift = ", ".join(f"{v:+.2f}" for v in t["shift_at_knots"])
        lines.append(f"    shift at {len(knots)} knots over {span}: [{shift}] {u}")
        if labels in ("none", "touch"):
            lines.append(f"    identified: {t.get('identified', 'the rest pose only')}")
            continue
        cov = t.get("held_out_coverage")
        held = "n/a" if cov is None else f"{cov:.2f} on {t['held_out_rows']} rows"
        base = t.get("base_routine_rms")
        rms = t.get("routine_rms")
        lines.append(
            f"    fit: routine rms {rms if rms is not None else float('nan'):.3f} {u} "
            f"(base {base if base is not None else float('nan'):.3f}) over {t['bins']} bins; "
            f"95 % coverage of held-out bins {held}"
        )
    return lines


def format_summary(summary: CalibrateSummary) -> str:
    lines = [
        f"calibrate {summary['session']} (labels: {summary['labels']}): "
        f"{summary['rows']} routine rows, {summary['compute_s']:.2f} s"
    ]
    if summary["labels"] == "none":
        lines.append(
            "  labels=none identifies only the rest pose (every joint at its 0 deg stop, no "
            "force); away from rest each curve is its prior, so estimates change little"
        )
    lines += format_targets(summary["targets"], summary["labels"])
    if summary.get("report"):
        lines.append(f"  report: {summary['report']}")
    return "\n".join(lines)


class CalibrateBusy(RuntimeError):
    """Another calibrate of the same session and labels is writing its report."""


def run(cfg: DictConfig | Config) -> CalibrateSummary:
    """Calibrate ``cfg.session`` with ``cfg.labels``; write the report
    (``<paths.reports>/calibrate/<session>-<labels>/``: ``report.md``, ``summary.json``).

    Raises
    ------
    FileExistsError
        That calibration was done before (its report or a target's calibrated version is
        there) and ``overwrite`` is false; checked before anything is read.
    CalibrateBusy
        Another calibrate of the same session and labels is running.
    """
    typed = validate_config(cfg)
    if not typed.session:
        raise CalibrateError("calibrate: name the session (session=<name>)")
    session, labels = typed.session, typed.labels
    out = out_dir(typed, session, labels)

    def busy(pid: str) -> CalibrateBusy:
        return CalibrateBusy(f"{session}: another calibrate (pid {pid}) is calibrating it")

    with exclusive_lock(out.parent / f".{out.name}.lock", busy):
        if not typed.overwrite:
            bases = (
                base_versions(Path(typed.paths.models)) if Path(typed.paths.models).is_dir() else {}
            )
            done = [out] if out.exists() else []
            done += [
                d
                for b in bases.values()
                if (d := b.parent / calibrated_name(b.name, session, labels)).exists()
            ]
            if done:
                raise FileExistsError(
                    f"{session}: already calibrated with labels={labels} ({done[0]}); pass "
                    "overwrite=true to replace it"
                )
        with live_view(typed, name=f"fibercal calibrate {session}", kind="calibrate") as view:
            summary = calibrate_session(typed, session, labels, view)
        clear_leftovers(out.parent)  # what a killed calibrate's report left behind
        with whole_folder(out) as tmp:
            write_json(tmp / "summary.json", summary)
            (tmp / REPORT).write_text(render_report(summary, HELD_OUT_FOLDS))
    summary["report"] = str(out / REPORT)
    return summary
