"""Calibration by touch: contacts of the stage's pad as constraints on every joint's session curve.

A touch at posture ``i`` measures where the pad met the tip (:func:`detect_contact`); through
:func:`rig.touch.contact_position_mm` it constrains the joints' session curves, the total
angle's and the mounting's offset and pitch, updated from their priors by repeated Gaussian
updates about the current mean (Gauss-Newton). The equations and the figures:
docs/session_calibration.md, "Calibration by touch" ("The maths").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.config import FingerConfig, StageTouchConfig
from rig.estimator.session_calibration import (
    SessionFit,
    SessionPrior,
    design,
    pose_groups,
)
from rig.touch import Mounting, contact_jacobian, contact_position_mm

#: The joint targets in the order of the kinematics (DIP, PIP, MCP), and the total.
JOINT_TARGETS = ("theta_dip_deg", "theta_pip_deg", "theta_mcp_deg")
TOTAL_TARGET = "theta_total_deg"
#: Std of one contact position, mm: the rms of the detected contacts against the twin's truth
#: (``make study-touch``, about 0.5 mm: the finger yields and its channels bend past the touch).
CONTACT_SD_MM = 0.5
#: Gauss-Newton passes of the linearised update.
ITERATIONS = 4
#: Stiffness of the hard pad alone, N/mm: a touch with too few loaded rows to fit its loading
#: line steps back from the threshold crossing by ``contact_force_n / PAD_N_PER_MM``.
PAD_N_PER_MM = 0.7
#: The change point's window ends this far past the threshold crossing, and its search starts
#: this far before it (0.06 N over a finger as soft as 0.03 N/mm), mm.
WINDOW_PAST_MM = 0.5
SEARCH_BEFORE_MM = 2.5
#: A stage at one position for this long while it should approach, with no load, stalled, s.
STALL_S = 0.3


class TouchError(ValueError):
    """A touch that cannot be used; the message names the posture."""


@dataclass(frozen=True)
class Contact:
    """One detected touch: where the pad met the tip and the rows before it."""

    posture: str
    position_mm: float
    #: Rows (indices into the phase's rows) of the settled posture just before the contact.
    before: NDArray[np.int64]
    peak_force_n: float
    loaded_rows: int
    #: The axis this contact was measured along, deg (None: ``stage.touch.axis_deg``); a
    #: second stage axis (the observability study) measures the same posture another way.
    axis_deg: float | None = None


def detect_contact(
    posture: str,
    t_s: ArrayLike,
    stage_mm: ArrayLike,
    force_n: ArrayLike,
    touch: StageTouchConfig,
    tendon_n: ArrayLike | None = None,
    light: ArrayLike | None = None,
    settle_rows: int = 8,
) -> Contact:
    """The contact of one touch phase from its rows (time, stage position, fingertip load, and
    where recorded the tendon cell and the light).

    The load's baseline is the rows before the pad advances from where it waited; a touch is
    the first ``contact_samples`` rows in a row above ``contact_force_n`` over it while the stage
    advances. The finger yields under the pad (0.05-0.3 N/mm flexed), so the load at the
    threshold is reached a few tenths of a mm past the first touch; the contact is the change
    point of the approach: the stage position ``c`` where every channel turns from flat to a
    line in ``max(s - c, 0)``, fitted jointly on the approach's rows below ``2.5`` thresholds
    (:func:`change_point_mm`). The tendon cell sees the tip's load through the joints' lever
    (several times the load itself) and the light its pinch. Raises :class:`TouchError` for a
    tip loaded at the start, a stalled stage, or no contact within the approach.
    """
    t = np.asarray(t_s, np.float64)
    s = np.asarray(stage_mm, np.float64)
    f = np.asarray(force_n, np.float64)
    n0 = max(3, min(10, f.size // 10))
    # The baseline is read where the pad waits backed off, just before it advances: the
    # phase's first rows can still carry the previous touch while its pad pulls away.
    lowest = int(np.argmin(s)) if s.size else 0
    advanced = np.flatnonzero(s[lowest:] > s[lowest] + 0.05)
    start = lowest + int(advanced[0]) if advanced.size else n0
    base = float(np.median(f[max(0, start - n0) : max(start, 1)]))
    thr = touch.contact_force_n
    if base > thr:
        raise TouchError(
            f"{posture}: the tip is already loaded at the start ({base:.2f} N before the pad "
            f"moved, over the {thr:.2f} N contact threshold)"
        )
    g = f - base
    above = g > thr
    run = np.convolve(above.astype(int), np.ones(touch.contact_samples, int), "valid")
    hits = np.flatnonzero(run >= touch.contact_samples)
    advancing = np.r_[False, np.diff(s) > 0]
    hits = [i for i in hits if advancing[max(i - 1, 0) : i + 2].any() or s[i] >= s[: i + 1].max()]
    if not hits:
        far = float(s.max())
        at = np.flatnonzero(np.isclose(s, far, atol=1e-3))
        held = float(t[at[-1]] - t[at[0]]) if at.size else 0.0
        if held > STALL_S:
            raise TouchError(
                f"{posture}: the stage stalled at {far:.2f} mm ({held:.1f} s without moving "
                "or touching the tip)"
            )
        raise TouchError(
            f"{posture}: no contact within the stage's travel (the pad reached {far:.2f} mm "
            f"and the tip stayed under {thr:.2f} N)"
        )
    i = int(hits[0])
    # The approach: the run of rising stage positions that ends at the detection.
    j0 = i
    while j0 > 0 and s[j0 - 1] < s[j0]:
        j0 -= 1
    # Past the threshold the finger's response bends (a tendon goes slack, a joint meets its
    # stop): the window ends WINDOW_PAST_MM beyond the crossing, and the touch lies at most
    # SEARCH_BEFORE_MM before it (the threshold over the softest finger).
    j1 = i
    while j1 + 1 < s.size and s[j1 + 1] > s[j1] and s[j1 + 1] <= s[i] + WINDOW_PAST_MM:
        j1 += 1
    window = np.arange(j0, j1 + 1)
    channels = [g]
    channels += [np.asarray(c, np.float64) for c in (tendon_n, light) if c is not None]
    channels = [c for c in channels if np.isfinite(c[window]).all()]
    position = change_point_mm(
        s[window], [c[window] for c in channels], lo_mm=s[i] - SEARCH_BEFORE_MM, hi_mm=s[i]
    )
    if position is None:
        position = s[i] - g[i] / PAD_N_PER_MM
    before = np.flatnonzero((np.arange(s.size) < i) & (s < position) & (np.arange(s.size) >= j0))
    before = before[-settle_rows:] if before.size else np.array([max(0, j0 - 1)])
    return Contact(posture, float(position), before, float(g.max()), int(window.size))


def change_point_mm(
    s: NDArray[np.float64],
    channels: list[NDArray[np.float64]],
    step_mm: float = 0.01,
    lo_mm: float = -np.inf,
    hi_mm: float = np.inf,
) -> float | None:
    """The stage position ``c`` where every channel best turns from a constant to a line in
    ``max(s - c, 0)`` (least squares, each channel weighted by its noise from the first
    differences, its MAD), searched on a ``step_mm`` grid over the rows' span within
    ``[lo_mm, hi_mm]``; None with too few rows."""
    if s.size < 6 or np.ptp(s) < 5 * step_mm:
        return None
    weights = []
    for c in channels:
        d = np.diff(c)
        sd = 1.4826 * float(np.median(np.abs(d - np.median(d)))) / np.sqrt(2.0)
        weights.append(1.0 / max(sd, 1e-6) ** 2)
    grid = np.arange(max(s[0], lo_mm), min(s[-1] - 2 * step_mm, hi_mm), step_mm)
    # Every candidate at once: y = a + b h, h = max(s - c, 0); the least-squares residual of
    # a line in h is Syy - Shy^2 / Shh on centred sums (a flat fit where h is all zero).
    h = np.maximum(s[None, :] - grid[:, None], 0.0)
    h = h[np.count_nonzero(h, axis=1) >= 2]
    grid = grid[: h.shape[0]]
    if grid.size == 0:
        return None
    hc = h - h.mean(axis=1, keepdims=True)
    shh = np.einsum("gi,gi->g", hc, hc)
    sse = np.zeros(grid.size)
    for y, w in zip(channels, weights, strict=True):
        yc = y - y.mean()
        shy = hc @ yc
        sse += w * (float(yc @ yc) - shy * shy / np.maximum(shh, 1e-12))
    return float(grid[int(np.argmin(sse))])


@dataclass
class TouchData:
    """What the update sees: per touch the contact and every target's deployed estimate
    (mean over the rows before it) and loading direction; per target the rest's estimates."""

    contacts: list[Contact]
    #: target -> (k,) deployed estimate at each touch
    m: dict[str, NDArray[np.float64]]
    direction: NDArray[np.float64]
    #: target -> the deployed estimates on the rest rows
    rest: dict[str, NDArray[np.float64]] = field(default_factory=dict)


def exchangeable_joints(priors: dict[str, SessionPrior]) -> dict[str, SessionPrior]:
    """The joints' priors with every joint as wide as the widest at each knot (the same
    fraction of each joint's range), curve and loop width: which joint a new mounting shifts
    is not what a few training sessions fix, and a touch's residual goes to the joints by
    their prior spreads (docs/session_calibration.md, "The prior of the joints")."""
    joints = [t for t in JOINT_TARGETS if t in priors]
    if len({len(priors[t].knots) for t in joints}) != 1:
        return dict(priors)

    def sds(p: SessionPrior) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        k = len(p.knots)
        w = np.full(k, p.curve_sd) if p.knot_sd is None else np.asarray(p.knot_sd)
        d = (
            np.full(k, p.direction_sd)
            if p.direction_knot_sd is None
            else np.asarray(p.direction_knot_sd)
        )
        return w, d

    w = np.max([sds(priors[t])[0] for t in joints], axis=0)
    d = np.max([sds(priors[t])[1] for t in joints], axis=0)
    out = dict(priors)
    for t in joints:
        out[t] = dataclasses.replace(
            priors[t],
            knot_sd=tuple(float(v) for v in w),
            direction_knot_sd=tuple(float(v) for v in d),
        )
    return out


def rest_sd(prior: SessionPrior) -> float:
    """How well the rest pose itself is known, deg: the training sessions' spread of the curve
    at its first knot (the finger sags at rest, by gravity and the hood springs, differently
    per mounting), not zero."""
    return float(np.sqrt(prior.covariance()[0, 0]))


@dataclass(frozen=True)
class TouchPosterior:
    """The joint posterior: every target's fit, the mounting, and the touches' residuals."""

    fits: dict[str, SessionFit]
    offset_mm: float
    offset_sd_mm: float
    pitch_deg: float
    pitch_sd_deg: float
    #: Measured minus predicted contact at each touch before and after the update, mm.
    residual_prior_mm: tuple[float, ...]
    residual_post_mm: tuple[float, ...]


def fit_touch(
    data: TouchData,
    priors: dict[str, SessionPrior],
    finger: FingerConfig,
    touch: StageTouchConfig,
    contact_sd_mm: float = CONTACT_SD_MM,
    use: tuple[str, ...] = ("rest", "touch", "total"),
    known: dict[str, NDArray[np.float64]] | None = None,
    known_sd_deg: float = 0.3,
    as_trained: bool = False,
) -> TouchPosterior:
    """The Gaussian posterior of every angle target's session curve and the mounting from the
    touches (linearised, :data:`ITERATIONS` passes). ``use`` switches the rest, the touches and
    the total's tie off for the study of what each identifies; ``known`` (target -> its value
    at each touch, to ``known_sd_deg``) adds a posture fixed at the touches by another
    measurement, the study's bound of what would close the gap. ``as_trained`` takes the
    joints' spreads as trained and pins the rest to zero (the study's ablation of
    :func:`exchangeable_joints` and :func:`rest_sd`)."""
    targets = [t for t in (*JOINT_TARGETS, TOTAL_TARGET) if t in priors]
    joints = [t for t in JOINT_TARGETS if t in priors]
    if len(joints) != 3:
        raise TouchError("the touch update needs the three joint targets' models")
    wide = dict(priors) if as_trained else exchangeable_joints(priors)
    blocks, covs, sl = {}, [], {}
    start = 0
    for t in targets:
        c = wide[t].covariance()
        sl[t] = slice(start, start + c.shape[0])
        start += c.shape[0]
        covs.append(c)
        blocks[t] = c
    n_w = start
    i_off, i_pitch = n_w, n_w + 1
    n = n_w + 2
    s0 = np.zeros((n, n))
    for t in targets:
        s0[sl[t], sl[t]] = blocks[t]
    s0[i_off, i_off] = max(touch.mount_offset_sd_mm, 1e-3) ** 2
    s0[i_pitch, i_pitch] = max(touch.mount_pitch_sd_deg, 1e-3) ** 2
    k = len(data.contacts)
    meas = np.array([c.position_mm for c in data.contacts])
    axes = [
        touch if c.axis_deg is None else dataclasses.replace(touch, axis_deg=c.axis_deg)
        for c in data.contacts
    ]
    x = {t: design(data.m[t], data.direction, priors[t].knots) for t in targets}
    resid = {t: float(priors[t].residual_sd.get("camera", 0.0)) for t in targets}

    # Linear rows that do not change with the linearisation: the rest and the total's tie.
    lin_rows, lin_y, lin_var = [], [], []
    if "rest" in use:
        for t in targets:
            r = data.rest.get(t)
            if r is None or r.size == 0:
                continue
            p, d, res, scatter = pose_groups(r, np.zeros_like(r), 0.0, priors[t].bin_width)
            xr = design(p, d, priors[t].knots)
            for row, y, v in zip(xr, res, scatter, strict=True):
                a = np.zeros(n)
                a[sl[t]] = row
                lin_rows.append(a)
                lin_y.append(y)
                # The rest pins the curve to the rest pose as well as the sessions' rests
                # agreed, not to an exact zero: the touch at rest measures the sag.
                spread = 0.0 if as_trained else rest_sd(priors[t])
                lin_var.append(priors[t].noise_sd("none") ** 2 + v + spread**2)
    for t, values in (known or {}).items():
        for i in range(k):
            a = np.zeros(n)
            a[sl[t]] = x[t][i]
            lin_rows.append(a)
            lin_y.append(float(values[i] - data.m[t][i]))
            lin_var.append(known_sd_deg**2)
    if "total" in use and TOTAL_TARGET in priors:
        for i in range(k):
            a = np.zeros(n)
            a[sl[TOTAL_TARGET]] = x[TOTAL_TARGET][i]
            for t in joints:
                a[sl[t]] -= x[t][i]
            lin_rows.append(a)
            lin_y.append(sum(data.m[t][i] for t in joints) - data.m[TOTAL_TARGET][i])
            lin_var.append(resid[TOTAL_TARGET] ** 2 + sum(resid[t] ** 2 for t in joints))

    mean = np.zeros(n)
    cov = s0
    theta_m = np.stack([data.m[t] for t in joints], axis=1)  # (k, 3)

    def contact(theta: NDArray[np.float64], mount: Mounting) -> NDArray[np.float64]:
        return np.array(
            [float(contact_position_mm(theta[i], finger, axes[i], mount)) for i in range(k)]
        )

    def jacobian(theta: NDArray[np.float64], mount: Mounting) -> NDArray[np.float64]:
        return np.stack([contact_jacobian(theta[i], finger, axes[i], mount) for i in range(k)])

    pred0 = contact(theta_m, Mounting())
    on_axis = np.array([c.axis_deg is None for c in data.contacts], np.float64)
    for _ in range(ITERATIONS if "touch" in use and k else 1):
        rows, ys, var = list(lin_rows), list(lin_y), list(lin_var)
        if "touch" in use and k:
            theta = theta_m + np.stack([x[t] @ mean[sl[t]] for t in joints], axis=1)
            mount = Mounting(0.0, 0.0, mean[i_pitch])
            g = contact(theta, mount) + on_axis * mean[i_off]
            jac = jacobian(theta, mount)  # (k, 4)
            for i in range(k):
                a = np.zeros(n)
                for j, t in enumerate(joints):
                    a[sl[t]] = jac[i, j] * x[t][i]
                # The base offset along this contact's axis (the first axis: the offset
                # itself; another: its projection, the offset's other part unmodelled).
                a[i_off] = 1.0 if data.contacts[i].axis_deg is None else 0.0
                a[i_pitch] = jac[i, 3]
                rows.append(a)
                # Linearised about the current mean: y - g(mean) + a . mean.
                ys.append(meas[i] - g[i] + a @ mean)
                var.append(
                    contact_sd_mm**2
                    + sum((jac[i, j] * resid[t]) ** 2 for j, t in enumerate(joints))
                )
        if not rows:
            break
        a_mat = np.asarray(rows)
        gain = np.linalg.solve(a_mat @ s0 @ a_mat.T + np.diag(var), a_mat @ s0)
        mean = gain.T @ np.asarray(ys)
        cov = s0 - s0 @ a_mat.T @ gain
    cov = 0.5 * (cov + cov.T)
    theta = theta_m + np.stack([x[t] @ mean[sl[t]] for t in joints], axis=1)
    on_axis = np.array([c.axis_deg is None for c in data.contacts], np.float64)
    post = contact(theta, Mounting(0.0, 0.0, mean[i_pitch])) + on_axis * mean[i_off]
    fits = {}
    for t in targets:
        pr = priors[t]
        fits[t] = SessionFit(
            knots=tuple(pr.knots),
            weights=tuple(float(v) for v in mean[sl[t]]),
            cov=tuple(tuple(float(v) for v in r) for r in cov[sl[t], sl[t]]),
            # Away from the touches the curve keeps its prior: the interval is the
            # uncalibrated one (scale and residual) on the posterior covariance.
            residual_sd=float(pr.residual_sd.get("uncalibrated", 0.0)),
            labels="touch",
            n_rows=k,
            n_bins=k,
            cov_scale=float(pr.interval_scale.get("uncalibrated", 1.0)),
        )
    return TouchPosterior(
        fits=fits,
        offset_mm=float(mean[i_off]),
        offset_sd_mm=float(np.sqrt(cov[i_off, i_off])),
        pitch_deg=float(mean[i_pitch]),
        pitch_sd_deg=float(np.sqrt(cov[i_pitch, i_pitch])),
        residual_prior_mm=tuple(float(v) for v in meas - pred0),
        residual_post_mm=tuple(float(v) for v in meas - post),
    )


def check_plausible(
    contacts: list[Contact],
    m: dict[str, NDArray[np.float64]],
    priors: dict[str, SessionPrior],
    finger: FingerConfig,
    touch: StageTouchConfig,
    n_sd: float = 5.0,
) -> None:
    """Refuse a contact further from where the prior puts the tip than ``n_sd`` of the prior's
    spread there allows (the curves' knot sds through the contact Jacobian, the mounting and a
    tip's travel under load): a pad that met something else, or a misread stage."""
    theta = np.stack([m[t] for t in JOINT_TARGETS], axis=1)
    priors = exchangeable_joints(priors)
    pred = contact_position_mm(theta, finger, touch)
    jac = contact_jacobian(theta, finger, touch)
    for i, c in enumerate(contacts):
        var = touch.mount_offset_sd_mm**2 + (jac[i, 3] * touch.mount_pitch_sd_deg) ** 2
        for j, t in enumerate(JOINT_TARGETS):
            pr = priors[t]
            xr = design(m[t][i : i + 1], 0.0, pr.knots)
            var += (jac[i, j] ** 2) * float((xr @ pr.covariance() @ xr.T)[0, 0]) + (
                jac[i, j] * pr.residual_sd.get("uncalibrated", 0.0)
            ) ** 2
        sd = float(np.sqrt(var + CONTACT_SD_MM**2))
        if abs(c.position_mm - pred[i]) > n_sd * sd:
            raise TouchError(
                f"{c.posture}: contact at {c.position_mm:.2f} mm, impossible for this finger "
                f"(the prior puts the tip at {pred[i]:.2f} mm, {n_sd:g} sd = {n_sd * sd:.2f} mm)"
            )


def expected_sd(
    totals_deg: list[float],
    priors: dict[str, SessionPrior],
    finger: FingerConfig,
    touch: StageTouchConfig,
) -> dict[str, float]:
    """The prior-predicted posterior sd (deg, rms over each target's knots) of every angle
    target's curve after touches at ``totals_deg`` on the nominal finger: what a set of
    postures identifies, before any session is touched (:func:`choose_postures`)."""
    from rig.kinematics import joint_angles_from_total

    th = np.array([joint_angles_from_total(t, finger) for t in totals_deg])
    data = TouchData(
        [Contact(f"touch[{i + 1}]", 0.0, np.array([0]), 0.0, 0) for i in range(len(totals_deg))],
        {**{t: th[:, j] for j, t in enumerate(JOINT_TARGETS)}, TOTAL_TARGET: th.sum(axis=1)},
        np.ones(len(totals_deg)),
        {t: np.zeros(1) for t in priors},
    )
    post = fit_touch(data, priors, finger, touch)
    return {
        t: float(np.sqrt(np.mean(np.diag(np.asarray(f.cov))[: len(f.knots)])))
        for t, f in post.fits.items()
    }


def choose_postures(
    candidates_deg: list[float],
    k: int,
    priors: dict[str, SessionPrior],
    finger: FingerConfig,
    touch: StageTouchConfig,
    target: str = TOTAL_TARGET,
) -> list[float]:
    """``k`` touch postures picked greedily from ``candidates_deg`` (the rest first: it fixes
    the mounting), each the one that most lowers ``target``'s expected posterior sd."""
    chosen = [0.0]
    while len(chosen) < k:
        rest = [c for c in candidates_deg if c not in chosen]
        best = min(
            rest, key=lambda c: expected_sd(sorted([*chosen, c]), priors, finger, touch)[target]
        )
        chosen = sorted([*chosen, best])
    return chosen
