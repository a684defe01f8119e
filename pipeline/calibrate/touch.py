"""``pipeline.calibrate labels=touch``: the session curves of every angle target from touches.

Each touch phase gives a contact (:func:`rig.touch_calibration.detect_contact`), the deployed
models' estimates before it the posture, and :func:`rig.touch_calibration.fit_touch` updates the
joints' and the total's curves jointly; ``force_n`` learns what the rest fixes. A bad touch is a
:class:`rig.touch_calibration.TouchError` naming the session and posture. See
docs/session_calibration.md (calibration by touch).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pandas as pd

from rig.estimator import LiveEstimator
from rig.estimator.session_calibration import ROUTINE_PHASES, SessionPrior, fit_session
from rig.touch_calibration import (
    JOINT_TARGETS,
    TOTAL_TARGET,
    TouchData,
    TouchError,
    TouchPosterior,
    check_plausible,
    detect_contact,
    fit_touch,
)

#: The touch routine's phases as align names them: ``rest[0]`` then ``touch[<i>]``.
TOUCH_KIND = "touch"


def is_touch_phase(name: str) -> bool:
    return str(name).startswith(f"{TOUCH_KIND}[")


def touch_routine_rows(df: pd.DataFrame, session: str) -> pd.DataFrame:
    """The touch routine's rows (its rest and its touches), checked: present and finished."""
    phase = df["phase"].astype(str)
    touch = phase.map(is_touch_phase)
    if not touch.any():
        raise TouchError(
            f"{session}: the recording has no touch routine (phases touch[i]); capture it with "
            "protocol.calibrate=true protocol.touch=true"
        )
    last = float(df.loc[touch, "t_s"].max())
    after = df[~touch & (phase != ROUTINE_PHASES[0])]
    if after.empty or float(after["t_s"].min()) < last:
        raise TouchError(
            f"{session}: the touch routine was interrupted (the session ends inside it)"
        )
    return df[touch | (phase == ROUTINE_PHASES[0])].reset_index(drop=True)


def later_rows(df: pd.DataFrame) -> pd.DataFrame:
    """The rows after a routine of either kind (what the session is scored on)."""
    phase = df["phase"].astype(str)
    return df[~(phase.isin(ROUTINE_PHASES) | phase.map(is_touch_phase))].reset_index(drop=True)


def touch_data(
    rows: pd.DataFrame, estimators: dict[str, LiveEstimator], touch: Any, session: str
) -> TouchData:
    """Contacts and the deployed estimates at each (one :class:`TouchError` naming the
    session and the posture for a touch that cannot be used)."""
    phase = rows["phase"].astype(str).to_numpy()
    values = {
        t: np.asarray(estimate_rows(e, rows).value, np.float64) for t, e in estimators.items()
    }
    direction = (
        rows["direction"].to_numpy(np.float64) if "direction" in rows else np.zeros(len(rows))
    )
    contacts, m, d = [], {t: [] for t in estimators}, []
    for name in dict.fromkeys(p for p in phase if is_touch_phase(p)):
        idx = np.flatnonzero(phase == name)
        g = rows.iloc[idx]
        try:
            c = detect_contact(
                name, g["t_s"].to_numpy(), g["stage_mm"].to_numpy(), g["force_n"].to_numpy(),
                touch,
                g["tendon_force_n"].to_numpy() if "tendon_force_n" in g else None,
                g["intensity_ratio"].to_numpy() if "intensity_ratio" in g else None,
            )  # fmt: skip
        except TouchError as exc:
            raise TouchError(f"{session}: {exc}") from exc
        contacts.append(c)
        at = idx[c.before]
        for t in estimators:
            m[t].append(float(np.nanmean(values[t][at])))
        d.append(float(np.sign(np.nanmean(direction[at]))))
    rest = np.flatnonzero(phase == ROUTINE_PHASES[0])
    return TouchData(
        contacts,
        {t: np.asarray(v) for t, v in m.items()},
        np.asarray(d),
        {t: values[t][rest] for t in estimators},
    )


def fit_touch_bank(
    cfg: Any, rows: pd.DataFrame, session: str, bases: dict[str, Any]
) -> tuple[list[Any], dict[str, Any]]:
    """Every target's touch fit as ``(target, base, estimator, fit, figures)`` on the touch
    routine's ``rows`` (:func:`touch_routine_rows`; nothing written), and the mounting the
    update found."""
    estimators = {t: LiveEstimator.load(b) for t, b in bases.items()}
    fits, mount = fit_touch_estimators(cfg, rows, session, estimators)
    return [(t, bases[t], estimators[t], *fits[t]) for t in bases], mount


def fit_touch_estimators(
    cfg: Any, rows: pd.DataFrame, session: str, estimators: dict[str, LiveEstimator]
) -> tuple[dict[str, tuple[dict[str, Any], dict[str, Any]]], dict[str, Any]]:
    """``{target: (fit, figures)}`` of every estimator from the touch routine's ``rows``, and
    the mounting the update found; the estimators as loaded or built in memory (evaluate's
    folds). A touch that cannot be used is a :class:`TouchError` naming session and posture."""
    touch = cfg.rig.stage.touch
    if touch is None:
        raise TouchError(f"{session}: the rig has no touch axis (rig.stage.touch)")
    priors: dict[str, SessionPrior] = {}
    for t, e in estimators.items():
        if e.session_prior is None:
            raise TouchError(
                f"{t} {e.version}: the model records no session prior (train it on sessions "
                "captured with protocol.calibrate=true)"
            )
        priors[t] = e.session_prior
    missing = [t for t in JOINT_TARGETS if t not in estimators]
    if missing:
        raise TouchError(f"{session}: labels=touch needs models of {', '.join(missing)}")
    angle = {t: e for t, e in estimators.items() if t in (*JOINT_TARGETS, TOTAL_TARGET)}
    data = touch_data(rows, angle, touch, session)
    finger = cfg.rig.finger
    try:
        check_plausible(data.contacts, data.m, priors, finger, touch)
    except TouchError as exc:
        raise TouchError(f"{session}: {exc}") from exc
    post = fit_touch(data, {t: priors[t] for t in angle}, finger, touch)
    fits: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {}
    for t, est in estimators.items():
        if t in post.fits:
            fit = post.fits[t]
            figures = touch_figures(t, fit, post, data)
        else:  # force and any other target: the rest, as labels=none
            value = np.asarray(_values(est, rows), np.float64)
            known = np.where(rows["phase"].astype(str) == ROUTINE_PHASES[0], 0.0, np.nan)
            fit = fit_session(value, known, priors[t], "none")
            fit = dataclasses.replace(fit, labels="touch")
            figures = {
                "unit": "N" if t.endswith("_n") else "deg",
                "knots": [round(float(k), 3) for k in fit.knots],
                "shift_at_knots": [round(float(v), 3) for v in fit.weights[: len(fit.knots)]],
                "bins": fit.n_bins,
                "identified": "the rest only (a touch fixes posture, not this target)",
            }
        fits[t] = (fit.to_json(), figures)
    mount = {
        "offset_mm": round(post.offset_mm, 3),
        "offset_sd_mm": round(post.offset_sd_mm, 3),
        "pitch_deg": round(post.pitch_deg, 3),
        "pitch_sd_deg": round(post.pitch_sd_deg, 3),
        "contacts_mm": [round(c.position_mm, 3) for c in data.contacts],
        "residual_prior_mm": [round(v, 3) for v in post.residual_prior_mm],
        "residual_post_mm": [round(v, 3) for v in post.residual_post_mm],
        "peak_force_n": [round(c.peak_force_n, 3) for c in data.contacts],
    }
    return fits, mount


def _values(est: LiveEstimator, rows: pd.DataFrame) -> Any:
    return estimate_rows(est, rows).value


#: The inputs ``LiveEstimator.estimate`` takes by position (as ``pipeline.calibrate``).
SEED = ("flexor_mm", "extensor_mm", "intensity_ratio")


def estimate_rows(est: LiveEstimator, rows: pd.DataFrame) -> Any:
    """The estimator on every row of a processed table, its inputs taken by name."""
    names = [n for n in dict.fromkeys([*est.reads, *SEED]) if n in rows]
    return est.estimate(**{name: rows[name].to_numpy(np.float64) for name in names})


def touch_figures(target: str, fit: Any, post: TouchPosterior, data: TouchData) -> dict[str, Any]:
    """The summary's figures of one angle target's touch fit."""
    knots = np.asarray(fit.knots)
    shift, _ = fit.apply(knots, 0.0)
    sd = np.sqrt(np.diag(np.asarray(fit.cov))[: knots.size])
    return {
        "unit": "deg",
        "knots": [round(float(k), 3) for k in knots],
        "shift_at_knots": [round(float(v), 3) for v in shift - knots],
        "knot_sd": [round(float(v), 3) for v in sd],
        "bins": len(data.contacts),
        "touches": len(data.contacts),
        "identified": (
            f"{len(data.contacts)} touches through the kinematics (contacts "
            + ", ".join(f"{c.position_mm:.2f}" for c in data.contacts)
            + " mm; predicted minus measured "
            + ", ".join(f"{-v:+.2f}" for v in post.residual_prior_mm)
            + " mm before the update, "
            + ", ".join(f"{-v:+.2f}" for v in post.residual_post_mm)
            + " mm after)"
        ),
    }
