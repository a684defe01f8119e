"""Align stage: every stream on the host clock, sampled at each frame's exposure -> dataset rows.

``python -m pipeline.align session=<name>`` reads ``data/raw/<name>.mcap`` and
``data/interim/<name>/markers.parquet`` and writes ``data/processed/<name>.parquet`` (schema:
:mod:`pipeline.dataset`) with ``<name>.report.json``, ``.report.md`` and ``.clocks.png`` beside
it; without ``session=``, every recording whose dataset is missing or stale. The clocks
(:mod:`.clocks`), the sampling at the exposures (:mod:`.resample`) and the features
(:mod:`rig.features`): docs/pipeline.md (align).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import pandas as pd
from omegaconf import DictConfig

from pipeline.align.rows import Aligned, AlignError, align_recording, truth_at_frames
from pipeline.config import Config, validate_config
from pipeline.dataset import processed_path, write_processed
from pipeline.files import (
    clear_leftovers,
    is_stale,
    markers_path,
    output_set,
    raw_path,
    select_sessions,
    session_names,
)
from pipeline.recording.reader import read_session_recording
from pipeline.stage import SessionsSummary

__all__ = ["AlignError", "Aligned", "align_recording", "align_session", "run", "truth_at_frames"]

log = logging.getLogger(__name__)


def align_session(cfg: Config, session: str) -> dict[str, Any]:
    """Align one session and write its dataset and report; return the report dict."""
    from pipeline.align.report import build_report, report_paths, write_report

    src, labels_path = raw_path(cfg, session), markers_path(cfg, session)
    out = processed_path(cfg.paths.processed, session)
    if cfg.session and out.exists() and not cfg.overwrite:
        raise FileExistsError(f"{session}: {out} exists; pass overwrite=true to replace it")
    if not labels_path.exists():
        raise AlignError(f"{session}: no {labels_path} (run `make extract` first)")
    t_start = time.perf_counter()
    rec = read_session_recording(src, session, AlignError)
    if rec.truncation:
        log.warning("%s: truncated recording: %s", session, rec.truncation)
    for warning in rec.warnings:  # e.g. a corrupt chunk skipped: its rows are missing
        log.warning("%s", warning)
    t_read = time.perf_counter()
    try:
        markers = pd.read_parquet(labels_path)
    except Exception as exc:  # pyarrow raises several types for an empty or damaged file
        raise AlignError(
            f"{session}: {labels_path}: not a readable parquet file ({exc}); run extract again"
        ) from exc
    result = align_recording(rec, markers, cfg, session)
    t_align = time.perf_counter()
    report = build_report(result, rec, session, src, labels_path, out)
    if report["label_ok_rows"] == 0:
        report["no_label"] = (
            f"{session}: no row has a camera label ({labels_path} labels no frame): the "
            "marker thresholds find no finger; check them on one of its frames with "
            f'`make markers-tune ARGS="markers_tune.image={src}"`'
        )
        log.warning("%s", report["no_label"])
    report["timing_s"] = {
        "read_recording": round(t_read - t_start, 3),
        "align": round(t_align - t_read, 3),
    }
    # The table and its report are one set: a killed align leaves the old set or the new one.
    with output_set(out, *report_paths(out).values()) as s:
        write_processed(result.rows, s.tmp(out))
        write_report(report, result, out, plot=cfg.align.plot, dest=s.tmp)
    report["timing_s"]["total"] = round(time.perf_counter() - t_start, 3)
    return report


def needs_run(cfg: DictConfig | Config, session: str | None = None) -> bool:
    """Whether the dataset of ``session`` (default ``cfg.session``; without one, of any
    recording) is missing or older than its recording or markers."""
    typed = validate_config(cfg)
    return any(
        is_stale(
            processed_path(typed.paths.processed, n), [raw_path(typed, n), markers_path(typed, n)]
        )
        for n in session_names(typed, session)
    )


def format_report(report: dict[str, Any]) -> str:
    """One session's lines for the terminal (:func:`pipeline.align.report.format_summary`)."""
    from pipeline.align.report import format_summary as _format

    return _format(report)


def format_summary(summary: SessionsSummary) -> str:
    """What :func:`run` did, for the terminal: the skipped sessions, then one block per session."""
    return "\n".join([*summary["skipped"], *map(format_report, summary["sessions"].values())])


def run(cfg: DictConfig | Config) -> SessionsSummary:
    """Align every selected session; return ``{"sessions": {name: report}, "skipped": [...]}``."""
    typed = validate_config(cfg)
    clear_leftovers(typed.paths.processed)  # what a killed align left behind
    names, notes = select_sessions(typed, lambda name: needs_run(typed, name), "align")
    for note in notes:
        log.info(note)
    done = {name: align_session(typed, name) for name in names}
    return {"sessions": done, "skipped": notes}
