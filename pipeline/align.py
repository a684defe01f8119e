"""Align stage: every stream on the host clock, sampled at each frame's exposure -> dataset rows.

``python -m pipeline.align session=<name>`` reads ``data/raw/<name>.mcap`` and
``data/interim/<name>/markers.parquet`` and writes ``data/processed/<name>.parquet`` (schema:
:mod:`pipeline.dataset`) with ``<name>.report.json``, ``<name>.report.md`` and
``<name>.clocks.png`` beside it. Without ``session=``, every recording whose dataset is missing or
older than its recording or markers.

How (pure functions on arrays, :mod:`pipeline.align_clocks` and :mod:`pipeline.align_resample`):

1. fit each device clock (board, motors, stage, camera) onto the host clock from its (device time,
   host receive time) pairs: the lower envelope, since receive latency is one-sided; unwrap
   counters, split at resets;
2. a frame's exposure on the host clock is its fitted instant minus
   ``rig.camera.exposure_to_host_ms``, the constant the envelope cannot see;
3. sample board, motors and stage at the exposures (linear between neighbours, never across a
   gap), the phase active then, and the camera labels of ``markers.parquet``;
4. features with :mod:`rig.features` (the live estimator's own functions): tendon mm from ticks
   relative to the rest pose, I0 and the intensity ratio, photodiode volts, the direction.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from pipeline import recording as rec_mod
from pipeline.align_clocks import ClockFit, ClockFitError, ClockFitParams, fit_clock
from pipeline.align_resample import (
    GAP,
    OUTSIDE,
    Gap,
    find_gaps,
    sample_linear,
    sample_previous,
)
from pipeline.config import Config, RigSchema, validate_config
from pipeline.dataset import COLUMNS, TRUTH_COLUMNS, processed_path, write_processed
from pipeline.extract import (
    is_stale,
    markers_path,
    raw_path,
    read_session_recording,
    select_sessions,
)
from pipeline.recording_reader import Recording
from rig import features
from rig.config import ConfigError, RigConfig, from_dict, validate

log = logging.getLogger(__name__)

#: Streams sampled at the exposures: (name, topic, device-time column, value columns).
STREAMS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    (
        "board",
        rec_mod.TOPIC_BOARD,
        "device_time_us",
        ("photodiode_counts", "force_x_n", "force_z_n"),
    ),
    ("motors", rec_mod.TOPIC_MOTOR_STATE, "device_time_ms", ("flexor_ticks", "extensor_ticks")),
    ("stage", rec_mod.TOPIC_STAGE, "device_time_ms", ("position_mm",)),
)
#: Topics without which a session cannot be aligned (the stage is optional: no press rig).
REQUIRED_TOPICS = (
    rec_mod.TOPIC_COLOR_META,
    rec_mod.TOPIC_BOARD,
    rec_mod.TOPIC_MOTOR_STATE,
    rec_mod.TOPIC_PHASE,
)
_NO_PHASE = "before_protocol"


class AlignError(ValueError):
    """A session cannot be aligned; the message starts with the session name and says why."""


def clock_units(rig: RigConfig) -> dict[str, tuple[float, int | None]]:
    """Device counts per second and counter modulus of each device, from the rig config."""
    return {
        "board": (1e6, rig.board.clock_wrap_us or None),
        "motors": (1e3, rig.motor.clock_wrap_ms or None),
        "stage": (1e3, rig.stage.clock_wrap_ms or None),
        "camera": (1e6, rig.camera.clock_wrap_us or None),
    }


def recorded_rig(rec: Recording, cfg: Config) -> tuple[RigConfig, str]:
    """The rig config the session was recorded with (its clocks, latency and geometry), or
    ``cfg.rig`` when the recording carries none that still validates; and which one it is."""
    data = rec.session.get("config")
    rig = data.get("rig") if isinstance(data, dict) else None
    if isinstance(rig, dict):
        try:
            return validate(from_dict(RigSchema, rig, "rig"), "rig"), "recording"
        except (ConfigError, TypeError) as exc:
            log.warning(
                "%s: recorded rig config not usable (%s); using the current one", rec.path, exc
            )
    return cfg.rig, "config"


def clock_params(cfg: Config) -> ClockFitParams:
    """The :class:`ClockFitParams` of ``cfg.align``."""
    a = cfg.align
    return ClockFitParams(
        window_s=a.window_s,
        reset_tolerance_s=a.reset_tolerance_ms * 1e-3,
        max_drift_ppm=a.max_drift_ppm,
        max_residual_s=a.max_residual_ms * 1e-3,
        max_resets=a.max_resets,
    )


@dataclass
class Aligned:
    """The result of :func:`align_recording`: rows to write and what the report says."""

    rows: pd.DataFrame
    clocks: dict[str, ClockFit]
    gaps: list[Gap]
    dropped: dict[str, int]
    t0_ns: float
    exposure_ns: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


def _rest_window_ns(
    phases: pd.DataFrame, tail_fraction: float, end_ns: float
) -> tuple[float, float]:
    """Host-time window of the last ``tail_fraction`` of the first rest phase."""
    ph = phases.sort_values("host_time_ns", kind="stable")
    rest = np.flatnonzero(ph["kind"].to_numpy() == "rest")
    if rest.size == 0:
        raise ValueError("no rest phase (needed for I0 and the rest pose)")
    k = int(rest[0])
    start = float(ph["host_time_ns"].iloc[k])
    stop = float(ph["host_time_ns"].iloc[k + 1]) if k + 1 < len(ph) else float(end_ns)
    return stop - tail_fraction * (stop - start), stop


def _in_window(t: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    return (t >= window[0]) & (t <= window[1])


def align_recording(rec: Recording, markers: pd.DataFrame, cfg: Config, session: str) -> Aligned:
    """Align one recording and its camera labels into dataset rows (no file is written).

    Raises
    ------
    AlignError
        ``<session>: ...`` for a missing topic, too few frames, a clock that cannot be fitted,
        no rest phase, or no frame left after dropping.
    """
    for topic in REQUIRED_TOPICS:
        if not rec.message_counts.get(topic):
            raise AlignError(f"{session}: topic {topic} has no messages; cannot align without it")
    a = cfg.align
    frames = rec.frames
    if len(frames) < a.min_frames:
        raise AlignError(
            f"{session}: {len(frames)} camera frames, at least {a.min_frames} are needed "
            "(align.min_frames)"
        )
    rig, rig_source = recorded_rig(rec, cfg)
    units, params = clock_units(rig), clock_params(cfg)

    def fit(name: str, table: pd.DataFrame, column: str) -> ClockFit:
        ups, wrap = units[name]
        try:
            return fit_clock(
                table[column].to_numpy(), table["host_time_ns"].to_numpy(),
                units_per_s=ups, wrap=wrap, params=params, name=name,
            )  # fmt: skip
        except ClockFitError as exc:
            raise AlignError(f"{session}: {column} of {name}: {exc}") from exc

    clocks = {"camera": fit("camera", frames, "device_time_us")}
    exposure_ns = clocks["camera"].host_time_ns - rig.camera.exposure_to_host_ms * 1e6
    t0_ns = float(exposure_ns.min())
    n = len(frames)
    values: dict[str, np.ndarray] = {}
    reasons = np.full(n, "", dtype=object)
    gaps: list[Gap] = []
    stream_t: dict[str, np.ndarray] = {}
    for name, topic, dev_col, cols in STREAMS:
        table = rec.tables[topic]
        if not rec.message_counts.get(topic) or table.empty:
            values.update({c: np.full(n, np.nan) for c in cols})
            continue
        clocks[name] = fit(name, table, dev_col)
        t = clocks[name].host_time_ns
        order = np.argsort(t, kind="stable")
        t = t[order]
        stream_t[name] = t
        tol_ns = getattr(a.max_gap_s, name) * 1e9
        v = table[list(cols)].to_numpy(np.float64)[order]
        out, status = sample_linear(t, v, exposure_ns, tol_ns)
        values.update({c: out[:, j] for j, c in enumerate(cols)})
        gaps.extend(find_gaps(t, tol_ns, name))
        for code, label in ((GAP, "gap"), (OUTSIDE, "outside")):
            hit = (status == code) & (reasons == "")
            reasons[hit] = f"{label}:{name}"
        if name == "stage" and "surface" in table.columns:
            idx = sample_previous(t, exposure_ns)
            surf = table["surface"].to_numpy(object)[order]
            values["surface"] = np.where(idx >= 0, surf[np.maximum(idx, 0)], "none")

    # Rest pose and I0 from the first rest phase (its last part: the start may still move).
    end_ns = max(float(stream_t["board"][-1]), float(stream_t["motors"][-1]))
    try:
        window = _rest_window_ns(rec.phases, a.rest_tail_fraction, end_ns)
        tb = stream_t["board"]
        b_order = np.argsort(clocks["board"].host_time_ns, kind="stable")
        counts = rec.board["photodiode_counts"].to_numpy(np.float64)[b_order]
        i0 = features.i0_from_rest_counts(counts[_in_window(tb, window)])
        m_order = np.argsort(clocks["motors"].host_time_ns, kind="stable")
        ticks = rec.motor_state[["flexor_ticks", "extensor_ticks"]].to_numpy(np.float64)[m_order]
        at_rest = ticks[_in_window(stream_t["motors"], window)]
        if at_rest.size == 0:
            raise ValueError("no motor state in the rest phase")
        rest_ticks = tuple(float(v) for v in np.median(at_rest, axis=0))
    except ValueError as exc:
        raise AlignError(f"{session}: {exc}") from exc

    flexor_mm, extensor_mm, ratio = features.features_from_raw(
        values["flexor_ticks"], values["extensor_ticks"], values["photodiode_counts"],
        i0_counts=i0, rest_ticks=(rest_ticks[0], rest_ticks[1]), motor=rig.motor,
    )  # fmt: skip

    # Phase active at each exposure (phase times are host times: the capture loop's ticks).
    ph = rec.phases.sort_values("host_time_ns", kind="stable")
    k = sample_previous(ph["host_time_ns"].to_numpy(np.float64), exposure_ns)
    names = ph["name"].astype(str).to_numpy(object)
    phase = np.where(k >= 0, names[np.maximum(k, 0)], _NO_PHASE)

    # Camera labels: markers.parquet rows by frame index and host time.
    key = ["frame", "host_time_ns"]
    meta = pd.DataFrame(
        {"frame": frames["index"].to_numpy(np.int64), "host_time_ns": frames["host_time_ns"]}
    )
    label_cols = [f"theta_{j}_deg" for j in ("dip", "pip", "mcp", "total")] + ["label_ok"]
    missing_cols = [c for c in [*key, *label_cols] if c not in markers.columns]
    if missing_cols:
        raise AlignError(f"{session}: markers.parquet lacks column {missing_cols[0]!r}")
    labels = meta.merge(markers[key + label_cols], on=key, how="left", validate="one_to_one")
    no_label = labels["label_ok"].isna().to_numpy()
    reasons[no_label & (reasons == "")] = "no_image"

    rows = pd.DataFrame(
        {
            "t_s": (exposure_ns - t0_ns) * 1e-9,
            "session": session,
            "frame": meta["frame"].to_numpy(np.int64),
            "flexor_mm": flexor_mm,
            "extensor_mm": extensor_mm,
            "intensity_ratio": ratio,
            "photodiode_v": features.photodiode_v_from_counts(
                values["photodiode_counts"], rig.board
            ),
            "force_n": np.hypot(values["force_x_n"], values["force_z_n"]),
            **{c: labels[c].to_numpy(np.float64) for c in label_cols[:4]},
            "label_ok": labels["label_ok"].fillna(False).to_numpy(bool),
            "direction": np.ones(n, np.int8),
            "phase": phase,
            # Beyond the schema: the stage and the exposure on the host clock.
            "stage_mm": values["position_mm"],
            "surface": values.get("surface", np.full(n, "none", dtype=object)),
            "exposure_host_ns": np.round(exposure_ns).astype(np.int64),
        }
    )
    truth_cols = truth_at_frames(rec.truth, meta["frame"].to_numpy(np.int64))
    if truth_cols is not None:
        for c, v in truth_cols.items():
            rows.insert(len(COLUMNS) + list(TRUTH_COLUMNS).index(c), c, v)

    order = np.argsort(exposure_ns, kind="stable")
    rows, reasons = rows.iloc[order].reset_index(drop=True), reasons[order]
    keep = reasons == ""
    dropped = {
        str(r): int(c) for r, c in zip(*np.unique(reasons[~keep], return_counts=True), strict=True)
    }
    rows = rows[keep].reset_index(drop=True)
    if rows.empty:
        raise AlignError(f"{session}: no frame left after dropping ({dropped})")
    # Loading/unloading over the kept rows in time order, as the live estimator sees them.
    rows["direction"] = features.direction_from_flexor_mm(rows["flexor_mm"].to_numpy())
    info = {
        "i0_counts": i0,
        "i0_counts_recorded": rec.i0_counts,
        "rest_ticks": list(rest_ticks),
        "rest_window_s": [(w - t0_ns) * 1e-9 for w in window],
        "recovered_recording": bool(rec.recovered),
        "frames_in_recording": n,
        "stage": "stage" in clocks,
        "rig_config_from": rig_source,
        "exposure_to_host_ms": rig.camera.exposure_to_host_ms,
    }
    return Aligned(rows, clocks, gaps, dropped, t0_ns, exposure_ns, info)


def truth_at_frames(truth: pd.DataFrame, frame_index: np.ndarray) -> dict[str, np.ndarray] | None:
    """The twin's truth at each frame (angles at its exposure, force interpolated there)."""
    if truth is None or truth.empty or "source" not in truth.columns:
        return None
    tf = truth[truth["source"] == "frame"].drop_duplicates("frame_index")
    steps = truth[truth["source"] == "step"]
    if tf.empty or steps.empty:
        return None
    tf = tf.set_index(tf["frame_index"].astype(np.int64)).reindex(frame_index)
    out = {f"true_{c}": tf[c].to_numpy(np.float64) for c in
           ("theta_dip_deg", "theta_pip_deg", "theta_mcp_deg", "theta_total_deg")}  # fmt: skip
    ts = steps["t_ns"].to_numpy(np.float64)
    order = np.argsort(ts, kind="stable")
    force = steps["force_n"].to_numpy(np.float64)[order]
    t_exp = tf["t_ns"].to_numpy(np.float64)
    out["true_force_n"] = np.interp(t_exp, ts[order], force, left=np.nan, right=np.nan)
    return out


# --------------------------------------------------------------------------------------------
# Stage


def align_session(cfg: Config, session: str) -> dict[str, Any]:
    """Align one session and write its dataset and report; return the report dict."""
    from pipeline.align_report import build_report, write_report

    src, labels_path = raw_path(cfg, session), markers_path(cfg, session)
    out = processed_path(cfg.paths.processed, session)
    if cfg.session and out.exists() and not cfg.overwrite:
        raise FileExistsError(f"{session}: {out} exists; pass overwrite=true to replace it")
    if not labels_path.exists():
        raise AlignError(f"{session}: no {labels_path} (run `make extract` first)")
    t_start = time.perf_counter()
    rec = read_session_recording(src, session, AlignError)
    t_read = time.perf_counter()
    markers = pd.read_parquet(labels_path)
    result = align_recording(rec, markers, cfg, session)
    t_align = time.perf_counter()
    write_processed(result.rows, out)
    report = build_report(result, rec, session, src, labels_path, out)
    report["timing_s"] = {
        "read_recording": round(t_read - t_start, 3),
        "align": round(t_align - t_read, 3),
    }
    write_report(report, result, out, plot=cfg.align.plot)
    report["timing_s"]["total"] = round(time.perf_counter() - t_start, 3)
    return report


def needs_run(cfg: Config, session: str) -> bool:
    """Whether the dataset of ``session`` is missing or older than its recording or markers."""
    return is_stale(
        processed_path(cfg.paths.processed, session),
        [raw_path(cfg, session), markers_path(cfg, session)],
    )


def format_summary(report: dict[str, Any]) -> str:
    """A few lines for the terminal (:func:`pipeline.align_report.format_summary`)."""
    from pipeline.align_report import format_summary as _format

    return _format(report)


def run(cfg: DictConfig | Config) -> dict[str, Any]:
    """Align every selected session; return ``{"sessions": {name: report}, "skipped": [...]}``."""
    typed = cfg if isinstance(cfg, Config) else validate_config(cfg)
    names, notes = select_sessions(typed, lambda name: needs_run(typed, name), "align")
    for note in notes:
        log.info(note)
    done = {name: align_session(typed, name) for name in names}
    return {"sessions": done, "skipped": notes}


@hydra.main(config_path="../configs", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    """Entry point: ``python -m pipeline.align [session=<name>] key=value ...``."""
    out = run(cfg)
    for note in out["skipped"]:
        print(note)
    for report in out["sessions"].values():
        print(format_summary(report))


if __name__ == "__main__":
    main()
