"""Extract stage: colour markers in every frame of a recording -> joint angles per frame.

``python -m pipeline.extract session=<name>`` reads ``data/raw/<name>.mcap`` and writes
``data/interim/<name>/markers.parquet`` with ``extract.json`` beside it; without ``session=``,
every recording whose markers are missing or stale; ``extract.mkv=<file>`` labels a k4arecorder
``.mkv`` alone. Detection is :mod:`pipeline.extract.markers`, in ``extract.n_jobs`` worker
processes. See docs/pipeline.md (extract) and docs/design.md §4.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from pipeline.config import Config, validate_config
from pipeline.extract.markers import angles_from_jpeg_frames, results_to_frame
from pipeline.files import (
    clear_leftovers,
    is_stale,
    markers_path,
    output_set,
    raw_path,
    select_sessions,
    session_names,
    write_json,
    write_parquet,
)
from pipeline.recording.reader import Recording, RecordingScan
from pipeline.recording.records import (
    TOPIC_COLOR_META,
    TOPIC_EVENTS,
    TOPIC_MOTOR_STATE,
    TOPIC_TRUTH,
    RecordingError,
)
from pipeline.stage import SessionsSummary
from rig.config import JOINTS, MARKERS

log = logging.getLogger(__name__)

#: The most severe flag kind of a frame names its status (``ok`` when it has none).
_STATUS_ORDER = ("missing", "ambiguous", "implausible")


#: The recording's tables the stage reads: frame metadata, the twin's truth, and what
#: ``Recording.truncation`` looks at; the others (board samples, half the messages) are not
#: decoded.
_TABLES = (TOPIC_COLOR_META, TOPIC_TRUTH, TOPIC_EVENTS, TOPIC_MOTOR_STATE)


class ExtractError(ValueError):
    """A recording cannot be extracted; the message starts with the session name."""


# --------------------------------------------------------------------------------------------
# The work


def frame_status(flags: str) -> str:
    """``ok`` or the most severe kind among ``;``-joined flags."""
    if not flags:
        return "ok"
    kinds = {f.split(":", 1)[0] for f in flags.split(";")}
    return next((k for k in _STATUS_ORDER if k in kinds), sorted(kinds)[0])


def cores_used(n_jobs: int) -> int:
    """Cores the stage's detection can occupy: ``n_jobs`` workers, at most one per core this
    process may run on (1 runs in this process)."""
    affinity = getattr(os, "sched_getaffinity", None)  # Linux; elsewhere every core
    available = len(affinity(0)) if affinity else os.cpu_count() or 1
    return max(1, min(int(n_jobs), available))


def markers_table(meta: pd.DataFrame, results: list[Any]) -> pd.DataFrame:
    """The ``markers.parquet`` table from frame metadata rows and their detection results."""
    df = results_to_frame(results)
    for m in MARKERS:
        df[f"{m}_status"] = [r.status.get(m, "missing") for r in results]
    df["status"] = [frame_status(f) for f in df["flags"]]
    head = pd.DataFrame(
        {
            "frame": meta["index"].to_numpy(np.int64),
            "host_time_ns": meta["host_time_ns"].to_numpy(np.int64),
            "device_time_us": meta["device_time_us"].to_numpy(np.int64),
        }
    )
    return pd.concat([head, df.reset_index(drop=True)], axis=1)


def truth_label_error(markers: pd.DataFrame, truth: pd.DataFrame) -> dict[str, Any] | None:
    """Camera labels against the twin's truth (``source == "frame"``), or None off the twin.

    Returns median / p95 / max |error| of the total angle over ``label_ok`` frames, and the
    number of ``label_ok`` frames in which the truth says a marker was not visible (must be 0).
    """
    if truth is None or "source" not in truth.columns:
        return None
    tf = truth[truth["source"] == "frame"]
    if tf.empty:
        return None
    tf = tf.drop_duplicates("frame_index").set_index(tf["frame_index"].astype(np.int64))
    ok = markers[markers["label_ok"]]
    ok = ok[ok["frame"].isin(tf.index)]
    err = {}
    for j in ("dip", "pip", "mcp", "total"):
        e = np.abs(
            ok[f"theta_{j}_deg"].to_numpy() - tf.loc[ok["frame"], f"theta_{j}_deg"].to_numpy()
        )
        err[j] = e
    hidden = 0
    if "markers_visible" in tf.columns:
        vis = tf.loc[ok["frame"], "markers_visible"]
        hidden = int(sum(not all(v.values()) for v in vis if isinstance(v, dict)))
    e = err["total"]
    return {
        "frames_compared": int(e.size),
        "label_ok_fraction": float(markers["label_ok"].mean()) if len(markers) else 0.0,
        "total_abs_err_deg": {
            "median": float(np.median(e)) if e.size else None,
            "p95": float(np.percentile(e, 95)) if e.size else None,
            "max": float(e.max()) if e.size else None,
        },
        "joint_median_abs_err_deg": {
            j: float(np.median(err[j])) if err[j].size else None for j in JOINTS
        },
        "label_ok_with_hidden_marker": hidden,
    }


def extract_session(cfg: Config, session: str) -> dict[str, Any]:
    """Detect markers in every frame of one session and write ``markers.parquet``.

    Raises
    ------
    ExtractError
        ``<session>: ...`` when the recording is unreadable, has no camera frames or fewer than
        ``extract.min_frames``.
    FileExistsError
        The output exists and ``overwrite`` is false (only when ``session=`` named it).
    """
    src, out = raw_path(cfg, session), markers_path(cfg, session)
    if cfg.session and out.exists() and not cfg.overwrite:
        raise FileExistsError(f"{session}: {out} exists; pass overwrite=true to replace it")
    t_start = time.perf_counter()
    table, rec = label_recording(cfg, src, session, tables=_TABLES)
    summary = _summary(cfg, session, src, out, table, t_start)
    summary["frames_without_image"] = len(rec.frames) - len(table)
    summary["recovered_recording"] = bool(rec.recovered)
    summary["truncated"] = rec.truncation
    summary["recording_warnings"] = list(rec.warnings)
    truth = truth_label_error(table, rec.truth)
    if truth is not None:
        summary["truth"] = truth
    return _write(out, table, summary)


#: ``status`` of a frame :func:`label_recording` was told not to detect (past ``until_ns``).
NOT_DETECTED = "not_detected"


def label_recording(
    cfg: Config,
    src: Path,
    session: str,
    *,
    images: bool = True,
    until_ns: int | None = None,
    tables: Collection[str] | None = None,
    progress: bool | None = None,
) -> tuple[pd.DataFrame, Recording]:
    """One pass over recording ``src``: its frames go to the marker detector as the scan reads
    them, its tables are built as it goes. Returns the markers table and the recording.

    Every stage that labels a recording's frames comes here (extract, and the routine of
    calibrate and session), so each has the same checks: an unreadable recording, no camera
    frames, fewer than ``extract.min_frames`` of them or of frames with image data are one
    :class:`ExtractError` naming ``session``. ``until_ns`` detects only the frames that reach
    the host up to then (the routine at a recording's start); ``images=False`` decodes no
    image. Frames not detected are in the table unlabelled (``label_ok`` false, status
    :data:`NOT_DETECTED`), so align keeps their rows.
    """
    detect = images
    scan = RecordingScan(src, images=detect, tables=tables)
    rows: list[tuple[int, int, int]] = []

    def jpegs() -> Iterator[bytes]:
        for f in scan:
            if until_ns is None or f.host_time_ns <= until_ns:
                rows.append((f.index, f.host_time_ns, f.device_time_us))
                yield f.jpeg
        # the frames after until_ns are read through (the tables), not detected

    try:
        if detect:
            results = _detect(cfg, jpegs(), while_waiting=lambda: scan.recording, progress=progress)
        else:
            results = []
            for _ in scan:
                pass
        rec = scan.recording
    except RecordingError as exc:
        raise ExtractError(f"{session}: {exc}") from exc
    if rec.truncation:
        log.warning("%s: truncated recording: %s", session, rec.truncation)
    for warning in rec.warnings:  # e.g. a corrupt chunk skipped: its frames are missing
        log.warning("%s", warning)
    n_meta = len(rec.frames)
    if n_meta == 0:
        raise ExtractError(f"{session}: no camera frames (topic /camera/color/meta is empty)")
    if n_meta < cfg.extract.min_frames:
        raise ExtractError(
            f"{session}: {n_meta} camera frames, at least {cfg.extract.min_frames} are needed "
            "(extract.min_frames)"
        )
    if not detect:
        return _undetected(rec.frames), rec
    table = _check_and_tabulate(cfg, session, rows, results)
    if until_ns is not None:
        rest = rec.frames[~rec.frames["index"].isin(table["frame"])]
        rest = rest[rest["host_time_ns"].to_numpy(np.int64) > until_ns]
        table = pd.concat([table, _undetected(rest)], ignore_index=True)
    return table, rec


def _undetected(frames: pd.DataFrame) -> pd.DataFrame:
    """Markers-table rows of frames not given to the detector: unlabelled."""
    out = pd.DataFrame(
        {
            "frame": frames["index"].to_numpy(np.int64),
            "host_time_ns": frames["host_time_ns"].to_numpy(np.int64),
            "device_time_us": frames["device_time_us"].to_numpy(np.int64),
            **{f"theta_{j}_deg": np.nan for j in ("dip", "pip", "mcp", "total")},
            "label_ok": np.zeros(len(frames), bool),
            "flags": "",
            "status": NOT_DETECTED,
        }
    )
    return out


def _detect(
    cfg: Config, images: Iterator[bytes], progress: bool | None = None, **kwargs: Any
) -> list[Any]:
    """The markers in every image, with the stage's ``extract`` settings."""
    e = cfg.extract
    return angles_from_jpeg_frames(
        images,
        cfg.markers,
        n_jobs=e.n_jobs,
        chunk_size=e.chunk_size,
        hard_stops_deg=cfg.rig.finger.hard_stops_deg,
        progress=e.progress if progress is None else progress,
        **kwargs,
    )


def _check_and_tabulate(
    cfg: Config, session: str, rows: list[tuple[int, int, int]], results: list[Any]
) -> pd.DataFrame:
    """The markers table of frames ``rows`` and their ``results``; too few is an error."""
    if len(results) < cfg.extract.min_frames:
        raise ExtractError(
            f"{session}: {len(results)} frames with image data, at least "
            f"{cfg.extract.min_frames} are needed (extract.min_frames)"
        )
    frame_meta = pd.DataFrame(rows, columns=["index", "host_time_ns", "device_time_us"])
    return markers_table(frame_meta, results)


def _summary(
    cfg: Config, session: str, src: Any, out: Any, table: pd.DataFrame, t_start: float
) -> dict[str, Any]:
    """What ``extract.json`` says of every source: counts, statuses and timing."""
    wall_s = time.perf_counter() - t_start
    cores = cores_used(cfg.extract.n_jobs)
    return {
        "session": session,
        "input": str(src),
        "output": str(out),
        "frames": len(table),
        "label_ok": int(table["label_ok"].sum()),
        "status_counts": {k: int(v) for k, v in table["status"].value_counts().items()},
        "n_jobs": cfg.extract.n_jobs,
        "cores": cores,
        "wall_s": round(wall_s, 3),
        "frames_per_s": round(len(table) / wall_s, 1) if wall_s > 0 else None,
        "frames_per_s_per_core": round(len(table) / wall_s / cores, 1) if wall_s > 0 else None,
    }


def _write(out: Any, table: pd.DataFrame, summary: dict[str, Any]) -> dict[str, Any]:
    if summary["label_ok"] == 0:
        summary["no_label"] = no_label_message(
            summary["session"], len(table), summary["status_counts"], summary["input"]
        )
        log.warning("%s", summary["no_label"])
    # The table and its summary are one set: a killed extract leaves the old pair or the new.
    with output_set(out, out.with_name("extract.json")) as s:
        write_parquet(s.tmp(out), table)
        write_json(s.tmp(out.with_name("extract.json")), summary)
    return summary


def no_label_message(session: str, frames: int, status_counts: dict[str, int], source: str) -> str:
    """What to say when no frame of a session got a camera label."""
    return (
        f"{session}: no frame of {frames} has a camera label (status {status_counts}): the "
        "marker thresholds (markers.*) find no finger in these images; check them on one of "
        f'its frames with `make markers-tune ARGS="markers_tune.image={source}"`'
    )


def extract_mkv(cfg: Config, path: str) -> dict[str, Any]:
    """Label every colour frame of a k4arecorder ``.mkv`` alone (``extract.mkv=<file>``).

    A first look at a real setup before any session is captured: no other stream, so its
    times are the recording's own (host time = device time). Writes
    ``<paths.interim>/<name>/markers.parquet`` and ``extract.json``, ``name`` being
    ``session=`` or the file's stem; the summary adds the recording's colour mode, serial and
    firmware (``camera``) and where the file was cut, if it was.

    Raises
    ------
    DeviceError
        One line naming the file: not a k4arecorder file, no colour track, a colour mode the
        project does not run.
    ExtractError
        Fewer frames than ``extract.min_frames``.
    """
    from pipeline.extract.frames import image_bytes
    from rig.hardware.kinect import KinectPlayback

    src = Path(path)
    session = cfg.session or src.stem
    out = markers_path(cfg, session)
    if out.exists() and not cfg.overwrite:
        raise FileExistsError(f"{session}: {out} exists; pass overwrite=true to replace it")
    t_start = time.perf_counter()
    camera = KinectPlayback(src)
    camera.start()
    rows: list[tuple[int, int, int]] = []

    def images() -> Iterator[bytes]:
        while (f := camera.read()) is not None:
            rows.append((f.index, f.host_time_ns, f.device_time_us))
            yield image_bytes(f)

    try:
        results = _detect(cfg, images())
        meta = camera.session_meta()
        truncated = camera.truncation
    finally:
        camera.stop()
    table = _check_and_tabulate(cfg, session, rows, results)
    summary = _summary(cfg, session, src, out, table, t_start)
    summary["truncated"] = truncated
    summary["camera"] = meta
    return _write(out, table, summary)


def needs_run(cfg: DictConfig | Config, session: str | None = None) -> bool:
    """Whether ``markers.parquet`` of ``session`` (default ``cfg.session``; without one, of any
    recording) is missing or older than its recording."""
    typed = validate_config(cfg)
    names = session_names(typed, session)
    return any(is_stale(markers_path(typed, n), [raw_path(typed, n)]) for n in names)


def run(cfg: DictConfig | Config) -> SessionsSummary:
    """Extract every selected session.

    Returns ``{"sessions": {name: summary}, "skipped": [messages]}``. With ``extract.mkv``
    that one recording alone (:func:`extract_mkv`).
    """
    typed = validate_config(cfg)
    if typed.extract.mkv:
        done = extract_mkv(typed, typed.extract.mkv)
        return {"sessions": {done["session"]: done}, "skipped": []}
    names, notes = select_sessions(typed, lambda name: needs_run(typed, name), "extract")
    for name in session_names(typed):  # what a killed extract of a session left behind
        clear_leftovers(markers_path(typed, name).parent)
    for note in notes:
        log.info(note)
    done = {name: extract_session(typed, name) for name in names}
    return {"sessions": done, "skipped": notes}


def format_report(s: dict[str, Any]) -> str:
    """One session's block for the terminal."""
    line = (
        f"extract {s['session']}: {s['frames']} frames, {s['label_ok']} label_ok "
        f"({s['status_counts']}) in {s['wall_s']:.1f} s ({s['frames_per_s']} frames/s, "
        f"{s['n_jobs']} jobs, {s['frames_per_s_per_core']} frames/s per core) -> {s['output']}"
    )
    if s.get("truncated"):
        line += f"\n  TRUNCATED recording: {s['truncated']}"
    camera = s.get("camera")
    if camera:
        line += (
            f"\n  camera: {camera.get('color_mode')}, serial {camera.get('serial')}, colour "
            f"firmware {camera.get('color_firmware')}"
            + ("" if camera.get("intrinsics") else "; no intrinsics")
        )
    if s.get("no_label"):
        line += f"\n  NO LABEL: {s['no_label']}"
    for warning in s.get("recording_warnings", []):
        line += f"\n  recording: {warning}"
    t = s.get("truth")
    if t and t["frames_compared"]:
        a = t["total_abs_err_deg"]
        line += (
            f"\n  vs truth: total-angle |error| median {a['median']:.3f} deg, p95 {a['p95']:.3f}"
            f" deg, max {a['max']:.2f} deg; label_ok frames with a hidden marker: "
            f"{t['label_ok_with_hidden_marker']}"
        )
    return line


def format_summary(summary: SessionsSummary) -> str:
    """What :func:`run` did, for the terminal: the skipped sessions, then one block per session."""
    return "\n".join([*summary["skipped"], *map(format_report, summary["sessions"].values())])
