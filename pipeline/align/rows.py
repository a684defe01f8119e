"""Align, the work on arrays: one recording and its labels -> dataset rows (no file written).

:func:`align_recording` fits every device clock (:mod:`pipeline.align.clocks`), puts each
frame's exposure on the host clock, samples board, motors and stage there
(:mod:`pipeline.align.resample`), computes the features with :mod:`rig.features` and joins the
camera labels and, on the twin, the truth. :mod:`pipeline.align` is the stage around it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.align.clocks import ClockFit, ClockFitError, ClockFitParams, fit_clock
from pipeline.align.resample import GAP, OUTSIDE, Gap, find_gaps, sample_linear, sample_previous
from pipeline.config import Config, RigSchema
from pipeline.dataset import COLUMNS, TRUTH_COLUMNS
from pipeline.recording import records as rec_mod
from pipeline.recording.reader import Recording
from rig import features
from rig.config import JOINTS, ConfigError, RigConfig, from_dict, validate

log = logging.getLogger(__name__)

#: Streams sampled at the exposures: (name, topic, device-time column, value columns).
STREAMS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    (
        "board",
        rec_mod.TOPIC_BOARD,
        "device_time_us",
        ("photodiode_counts", "force_x_n", "force_z_n", "tendon_force_n"),
    ),
    (
        "motors",
        rec_mod.TOPIC_MOTOR_STATE,
        "device_time_ms",
        ("flexor_ticks", "extensor_ticks", "flexor_load", "extensor_load"),
    ),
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


def _fitter(rig: RigConfig, params: ClockFitParams, session: str):
    units = clock_units(rig)

    def fit(name: str, table: pd.DataFrame, column: str) -> ClockFit:
        ups, wrap = units[name]
        try:
            return fit_clock(
                table[column].to_numpy(), table["host_time_ns"].to_numpy(),
                units_per_s=ups, wrap=wrap, params=params, name=name,
            )  # fmt: skip
        except ClockFitError as exc:
            raise AlignError(f"{session}: {column} of {name}: {exc}") from exc

    return fit


@dataclass
class _Sampled:
    """Every stream at the exposures, and why a frame has no value (``""``: it has all)."""

    values: dict[str, np.ndarray]
    reasons: np.ndarray
    gaps: list[Gap]
    #: Per stream: its samples' instants, ascending, and the order that sorts its table.
    timeline: dict[str, tuple[np.ndarray, np.ndarray]]


def _sample_streams(
    rec: Recording, clocks: dict[str, ClockFit], fit: Any, exposure_ns: np.ndarray, cfg: Config
) -> _Sampled:
    n = exposure_ns.size
    out = _Sampled({}, np.full(n, "", dtype=object), [], {})
    for name, topic, dev_col, cols in STREAMS:
        table = rec.tables[topic]
        if not rec.message_counts.get(topic) or table.empty:  # only the stage is optional
            out.values.update({c: np.full(n, np.nan) for c in cols})
            continue
        clocks[name] = fit(name, table, dev_col)
        order = np.argsort(clocks[name].host_time_ns, kind="stable")
        t = clocks[name].host_time_ns[order]
        out.timeline[name] = (t, order)
        tol_ns = getattr(cfg.align.max_gap_s, name) * 1e9
        v, status = sample_linear(
            t, table[list(cols)].to_numpy(np.float64)[order], exposure_ns, tol_ns
        )
        if name == "motors":  # the loads the stretch is made of, smoothed as the front end does
            tau_s = cfg.align.load_tau_s
            for c in ("flexor_load", "extensor_load"):
                lp = features.smooth_loads(t * 1e-9, table[c].to_numpy(np.float64)[order], tau_s)
                lp_at = sample_linear(t, lp[:, None], exposure_ns, tol_ns)[0]
                out.values[f"{c}_smoothed"] = lp_at[:, 0]
        out.values.update({c: v[:, j] for j, c in enumerate(cols)})
        out.gaps.extend(find_gaps(t, tol_ns, name))
        for code, label in ((GAP, "gap"), (OUTSIDE, "outside")):
            out.reasons[(status == code) & (out.reasons == "")] = f"{label}:{name}"
        if name == "stage" and "surface" in table.columns:
            k = sample_previous(t, exposure_ns)
            surface = table["surface"].to_numpy(object)[order]
            out.values["surface"] = np.where(k >= 0, surface[np.maximum(k, 0)], "none")
    out.values.setdefault("surface", np.full(n, "none", dtype=object))
    return out


def _rest_reference(
    rec: Recording, s: _Sampled, tail_fraction: float
) -> tuple[float, tuple[float, float], tuple[float, float], tuple[float, float], float]:
    """I0 (counts), the rest ticks and loads (flexor, extensor), the host-time window they
    come from, and the tendon load cell's rest tension (NaN without a cell)."""
    tb, b_order = s.timeline["board"]
    tm, m_order = s.timeline["motors"]
    window = _rest_window_ns(rec.phases, tail_fraction, max(float(tb[-1]), float(tm[-1])))
    counts = rec.board["photodiode_counts"].to_numpy(np.float64)[b_order]
    in_rest = _in_window(tb, window)
    i0 = features.i0_from_rest_counts(counts[in_rest])
    cell = rec.board["tendon_force_n"].to_numpy(np.float64)[b_order][in_rest]
    cell = cell[np.isfinite(cell)]
    rest_cell_n = float(np.median(cell)) if cell.size else float("nan")
    cols = ["flexor_ticks", "extensor_ticks", "flexor_load", "extensor_load"]
    at_rest = rec.motor_state[cols].to_numpy(np.float64)[m_order][_in_window(tm, window)]
    if at_rest.size == 0:
        raise ValueError("no motor state in the rest phase")
    rest = np.median(at_rest[:, :2], axis=0)
    loads = features.rest_loads_from_samples(at_rest[:, 2], at_rest[:, 3])
    return i0, (float(rest[0]), float(rest[1])), loads, window, rest_cell_n


def _phase_at(phases: pd.DataFrame, exposure_ns: np.ndarray) -> np.ndarray:
    """Name of the phase active at each exposure (phase times are the capture loop's host ticks)."""
    ph = phases.sort_values("host_time_ns", kind="stable")
    k = sample_previous(ph["host_time_ns"].to_numpy(np.float64), exposure_ns)
    names = ph["name"].astype(str).to_numpy(object)
    return np.where(k >= 0, names[np.maximum(k, 0)], _NO_PHASE)


_LABELS = ("theta_dip_deg", "theta_pip_deg", "theta_mcp_deg", "theta_total_deg", "label_ok")


def check_labels(
    markers: pd.DataFrame,
    session: str,
    hard_stops_deg: Any,
    margin_deg: float,
    sum_tolerance_deg: float | None = None,
    allow: Any = None,
) -> None:
    """Refuse camera labels no extract run writes: a non-bool ``label_ok``, or on a
    ``label_ok`` row an angle that is not finite or lies beyond the hard stops +- ``margin_deg``
    (the extract stage's own plausibility rule; the total against the joints' summed range), or
    a total further than ``sum_tolerance_deg`` from DIP + PIP + MCP. ``allow`` (the
    ``validation`` config) turns a finite angle out of range (``allow_out_of_range``) or a
    total that is not the sum (``allow_label_sum_mismatch``) into a warning."""
    if not pd.api.types.is_bool_dtype(markers["label_ok"]):
        raise AlignError(
            f"{session}: markers.parquet column 'label_ok': dtype {markers['label_ok'].dtype}, "
            "expected bool"
        )
    ok = markers["label_ok"].to_numpy(bool)
    stops = {j: getattr(hard_stops_deg, j) for j in JOINTS}
    stops["total"] = [sum(v[0] for v in stops.values()), sum(v[1] for v in stops.values())]
    angles = {}
    for joint, (lo, hi) in stops.items():
        col = f"theta_{joint}_deg"
        try:
            angle = angles[joint] = markers[col].to_numpy(np.float64)
        except (TypeError, ValueError) as exc:
            raise AlignError(
                f"{session}: markers.parquet column {col!r}: dtype {markers[col].dtype}, "
                "expected float"
            ) from exc
        margin = margin_deg * (3 if joint == "total" else 1)
        bad = ok & ~((angle >= lo - margin) & (angle <= hi + margin))  # NaN fails this too
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            _refuse_or_warn(
                f"{session}: markers.parquet row {i} (frame {markers['frame'].iloc[i]}): "
                f"{col}={angle[i]} on a label_ok row is not finite or beyond "
                f"[{lo - margin}, {hi + margin}] deg ({int(bad.sum())} such rows)",
                "allow_out_of_range" if np.isfinite(angle[bad]).all() else None,
                allow,
            )
    if sum_tolerance_deg is None:
        return
    joints = angles["dip"] + angles["pip"] + angles["mcp"]
    gap = np.abs(angles["total"] - joints)
    bad = ok & np.isfinite(gap) & (gap > sum_tolerance_deg)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        _refuse_or_warn(
            f"{session}: markers.parquet row {i} (frame {markers['frame'].iloc[i]}): "
            f"theta_total_deg={angles['total'][i]:.6g} differs from DIP + PIP + MCP = "
            f"{joints[i]:.6g} by {gap[i]:.6g} deg, more than rig.camera.label_sum_tolerance_deg "
            f"= {sum_tolerance_deg:g} ({int(bad.sum())} such rows)",
            "allow_label_sum_mismatch",
            allow,
        )


def _refuse_or_warn(message: str, switch: str | None, allow: Any) -> None:
    if switch is not None and bool(getattr(allow, switch, False)):
        log.warning("%s (accepted: validation.%s=true)", message, switch)
        return
    hint = f"; pass validation.{switch}=true to accept it" if switch else ""
    raise AlignError(message + hint)


def _labels_at(frames: pd.DataFrame, markers: pd.DataFrame, session: str) -> pd.DataFrame:
    """``markers.parquet`` rows in frame-metadata order, matched on frame index and host time."""
    key = ["frame", "host_time_ns"]
    missing = [c for c in [*key, *_LABELS] if c not in markers.columns]
    if missing:
        raise AlignError(f"{session}: markers.parquet lacks column {missing[0]!r}")
    meta = pd.DataFrame(
        {"frame": frames["index"].to_numpy(np.int64), "host_time_ns": frames["host_time_ns"]}
    )
    try:
        labels = meta.merge(markers[[*key, *_LABELS]], on=key, how="left", validate="one_to_one")
    except pd.errors.MergeError as exc:
        raise AlignError(f"{session}: markers.parquet has duplicate frames ({exc})") from exc
    # A frame the table has at another host time is not a frame without an image: the table is
    # of another recording, or was edited (int64 compared as such: ns overflow a float's digits).
    table_ns = markers.drop_duplicates("frame").set_index("frame")["host_time_ns"]
    known = meta["frame"].isin(table_ns.index).to_numpy()
    recorded = meta["host_time_ns"].to_numpy(np.int64)[known]
    listed = table_ns.reindex(meta["frame"][known]).to_numpy(np.int64)
    other = recorded != listed
    if other.any():
        i = int(np.flatnonzero(other)[0])
        raise AlignError(
            f"{session}: markers.parquet's host_time_ns disagrees with the recording's for "
            f"{int(other.sum())} of {int(known.sum())} frames it has (first: frame "
            f"{int(meta['frame'][known].iloc[i])}, {int(listed[i])} ns in the table, "
            f"{int(recorded[i])} ns recorded): it was not extracted from this recording, or was "
            "edited; run `make extract` again"
        )
    return labels


def align_recording(rec: Recording, markers: pd.DataFrame, cfg: Config, session: str) -> Aligned:
    """Align one recording and its camera labels into dataset rows (no file is written).

    Parameters
    ----------
    rec
        The session's recording (:func:`pipeline.recording.read_recording`).
    markers
        Its ``markers.parquet`` table (:mod:`pipeline.extract`).
    cfg
        The validated config (``align`` tolerances; the rig numbers come from the recording).
    session
        Name for the rows and the messages.

    Raises
    ------
    AlignError
        ``<session>: ...`` for a missing topic, too few frames, a clock that cannot be fitted,
        no rest phase, or no frame left after dropping.
    """
    for topic in REQUIRED_TOPICS:
        if not rec.message_counts.get(topic):
            raise AlignError(f"{session}: topic {topic} has no messages; cannot align without it")
    frames = rec.frames
    n = len(frames)
    if n < cfg.align.min_frames:
        raise AlignError(
            f"{session}: {n} camera frames, at least {cfg.align.min_frames} are needed "
            "(align.min_frames)"
        )
    rig, rig_source = recorded_rig(rec, cfg)
    fit = _fitter(rig, clock_params(cfg), session)
    clocks = {"camera": fit("camera", frames, "device_time_us")}
    exposure_ns = clocks["camera"].host_time_ns - rig.camera.exposure_to_host_ms * 1e6
    t0_ns = float(exposure_ns.min())
    s = _sample_streams(rec, clocks, fit, exposure_ns, cfg)
    try:
        i0, rest_ticks, rest_loads, window, rest_cell_n = _rest_reference(
            rec, s, cfg.align.rest_tail_fraction
        )
    except ValueError as exc:
        raise AlignError(f"{session}: {exc}") from exc
    v = s.values
    flexor_mm, extensor_mm, ratio = features.features_from_raw(
        v["flexor_ticks"], v["extensor_ticks"], v["photodiode_counts"],
        i0_counts=i0, rest_ticks=rest_ticks, motor=rig.motor,
    )  # fmt: skip
    flexor_stretch, extensor_stretch = features.tendon_stretch_mm_from_loads(
        v["flexor_load_smoothed"], v["extensor_load_smoothed"], rest_loads,
        rig.finger.tendon_compliance_mm_per_n, rig.motor,
    )  # fmt: skip
    if cfg.align.tension_source == "load_cell":
        flexor_stretch = rig.finger.tendon_compliance_mm_per_n * features.flexor_tension_change_n(
            v["flexor_load_smoothed"], rest_loads[0], v["tendon_force_n"], rest_cell_n, rig.motor
        )
    if not markers.empty and all(c in markers.columns for c in _LABELS):
        # The tolerance of the labels' format: the recording's rig if it records one.
        tolerance = rig.camera.label_sum_tolerance_deg
        if tolerance is None:
            tolerance = cfg.rig.camera.label_sum_tolerance_deg
        check_labels(
            markers, session, rig.finger.hard_stops_deg, cfg.markers.angle_margin_deg,
            tolerance, cfg.validation,
        )  # fmt: skip
    labels = _labels_at(frames, markers, session)
    s.reasons[labels["label_ok"].isna().to_numpy() & (s.reasons == "")] = "no_image"
    rows = pd.DataFrame(
        {
            "t_s": (exposure_ns - t0_ns) * 1e-9,
            "session": session,
            "frame": labels["frame"].to_numpy(np.int64),
            "flexor_mm": flexor_mm,
            "extensor_mm": extensor_mm,
            "intensity_ratio": ratio,
            "photodiode_v": features.photodiode_v_from_counts(v["photodiode_counts"], rig.board),
            "force_n": np.hypot(v["force_x_n"], v["force_z_n"]),
            **{c: labels[c].to_numpy(np.float64) for c in _LABELS[:4]},
            "label_ok": labels["label_ok"].fillna(False).to_numpy(bool),
            "direction": np.ones(n, np.float64),
            "phase": _phase_at(rec.phases, exposure_ns),
            # Beyond the schema: the motors' present loads (a tendon-tension proxy models may
            # take as inputs, as rig.estimator.front_end passes them), the stage, the exposure time.
            "flexor_load": v["flexor_load"],
            "extensor_load": v["extensor_load"],
            "tendon_force_n": v["tendon_force_n"],
            "flexor_stretch_mm": flexor_stretch,
            "extensor_stretch_mm": extensor_stretch,
            "stage_mm": v["position_mm"],
            "surface": v["surface"],
            "exposure_host_ns": np.round(exposure_ns).astype(np.int64),
        }
    )
    truth = truth_at_frames(rec.truth, rows["frame"].to_numpy(np.int64))
    for c, col in (truth or {}).items():
        rows.insert(len(COLUMNS) + list(TRUTH_COLUMNS).index(c), c, col)
    order = np.argsort(exposure_ns, kind="stable")
    rows, reasons = rows.iloc[order].reset_index(drop=True), s.reasons[order]
    keep = reasons == ""
    kinds, counts = np.unique(reasons[~keep], return_counts=True)
    dropped = {str(r): int(c) for r, c in zip(kinds, counts, strict=True)}
    rows = rows[keep].reset_index(drop=True)
    if rows.empty:
        raise AlignError(f"{session}: no frame left after dropping ({dropped})")
    # Loading/unloading over the kept rows in time order, as the live estimator sees them.
    rows["direction"] = features.direction_from_flexor_mm(rows["flexor_mm"].to_numpy())
    info = {
        "i0_counts": i0,
        "i0_counts_recorded": rec.i0_counts,
        "rest_ticks": list(rest_ticks),
        "rest_loads": list(rest_loads),
        "rest_window_s": [(w - t0_ns) * 1e-9 for w in window],
        "recovered_recording": bool(rec.recovered),
        "truncated": rec.truncation,
        "recording_warnings": list(rec.warnings),
        "frames_in_recording": n,
        "stage": "stage" in clocks,
        "rig_config_from": rig_source,
        "exposure_to_host_ms": rig.camera.exposure_to_host_ms,
    }
    return Aligned(rows, clocks, s.gaps, dropped, t0_ns, exposure_ns, info)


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
