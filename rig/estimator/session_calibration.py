"""Session calibration: a Bayesian update of a deployed model to the session the rig is in.

On a new mounting the deployed estimate ``m`` of a target errs by a smooth curve of ``m`` and a
loop that opens with the loading direction ``d``: ``y = m + sum_k w_k h_k(m) + d sum_k v_k h_k(m)
+ e``. The deployed model is the prior (:class:`SessionPrior`), the session's routine the data
(camera labels, or only the rest pose: :func:`pose_groups`), and the posterior
(:class:`SessionFit`) is closed form; with no data it is the prior, and the calibrated model
equals the deployed one. See docs/session_calibration.md ("The update").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.kinematics import tendon_commands_from_total

#: How the routine is labelled: the Kinect's joint angles, or only what physics fixes.
LABEL_MODES = ("camera", "none")
#: The deployed model before any routine: its interval is the prior predictive.
UNCALIBRATED = "uncalibrated"
#: Every mode an interval is sized for (:attr:`SessionPrior.interval_scale`).
INTERVAL_MODES = (UNCALIBRATED, *LABEL_MODES)
#: Phases of the routine, as align names them (the session's first rest and the close/release).
ROUTINE_PHASES = ("rest[0]", "calibrate[1]")
#: The routine's rest before it closes (the session's I0, rest ticks and loads), and its holds at
#: the top and the bottom of the close and release, s.
ROUTINE_REST_S = 2.0
ROUTINE_HOLD_S = 1.0
#: Share of the commanded top travel the flexor must reach, or the routine counts as stalled.
MIN_TRAVEL_FRACTION = 0.8
#: Knots of the session curve over the target's range.
N_KNOTS = 10
#: Correlation length of neighbouring knots' weights, in knot spacings.
CORRELATION_KNOTS = 2.0
#: Smallest prior std kept, so a prior learned on few sessions never forbids an update.
MIN_PRIOR_SD = 0.02


def hat_basis(m: ArrayLike, knots: ArrayLike) -> NDArray[np.float64]:
    """Hat functions on ``knots`` at ``m`` (clamped to the knots' range): shape ``(n, K)``."""
    k = np.asarray(knots, np.float64)
    x = np.clip(np.atleast_1d(np.asarray(m, np.float64)), k[0], k[-1])
    i = np.clip(np.searchsorted(k, x, side="right") - 1, 0, k.size - 2)
    t = (x - k[i]) / (k[i + 1] - k[i])
    out = np.zeros((x.size, k.size))
    rows = np.arange(x.size)
    out[rows, i] = 1.0 - t
    out[rows, i + 1] += t
    return out


def knot_correlation(n_knots: int, length_knots: float = CORRELATION_KNOTS) -> NDArray[np.float64]:
    """Squared-exponential correlation of the knots' weights (smooth session curves)."""
    d = np.subtract.outer(np.arange(n_knots), np.arange(n_knots))
    return np.exp(-0.5 * (d / length_knots) ** 2)


@dataclass(frozen=True)
class SessionPrior:
    """How far sessions move a target: the update's prior, and the intervals it implies.

    ``knot_sd`` is the prior sd of the curve at each knot (sessions agree at rest and drift
    apart with flexion); without it (artifacts written before it) every knot has ``curve_sd``.
    The 95 % interval of mode ``u`` (:data:`INTERVAL_MODES`) is the predictive one with its
    session part scaled: ``var = net^2 + interval_scale[u]^2 * x' S x + residual_sd[u]^2``,
    ``S`` the prior (uncalibrated) or the posterior covariance of the curve, both sized on the
    training sessions (:func:`pipeline.train.session_shift.session_calibration_priors`).
    ``bin_noise_sd`` is the std of one routine bin about the session's curve, the noise of the
    update; without it the update takes ``residual_sd`` of its mode. ``noise_scale[u]`` scales
    it for an update with labels ``u`` (how far the training sessions said to trust them).
    """

    knots: tuple[float, ...]
    curve_sd: float
    direction_sd: float
    bin_width: float
    residual_sd: dict[str, float] = field(default_factory=dict)
    knot_sd: tuple[float, ...] | None = None
    interval_scale: dict[str, float] = field(default_factory=dict)
    bin_noise_sd: float | None = None
    #: The prior sd of the loop's half-width at each knot; None: one width for the range.
    direction_knot_sd: tuple[float, ...] | None = None
    noise_scale: dict[str, float] = field(default_factory=dict)

    def covariance(self) -> NDArray[np.float64]:
        """The prior covariance of ``[w, v]`` (:func:`design`'s columns)."""
        k = len(self.knots)
        sd = np.full(k, self.curve_sd) if self.knot_sd is None else np.asarray(self.knot_sd)
        sd = np.maximum(sd, MIN_PRIOR_SD)
        cov = np.zeros((2 * k, 2 * k))
        cov[:k, :k] = np.outer(sd, sd) * knot_correlation(k)
        if self.direction_knot_sd is None:  # one loop width: every v_k the same draw
            cov[k:, k:] = max(self.direction_sd, MIN_PRIOR_SD) ** 2
        else:
            dsd = np.maximum(np.asarray(self.direction_knot_sd), MIN_PRIOR_SD)
            cov[k:, k:] = np.outer(dsd, dsd) * knot_correlation(k)
        return cov

    def noise_sd(self, labels: str) -> float:
        """Std of one routine bin about the session's curve, for an update with ``labels``."""
        scale = float(self.noise_scale.get(labels, 1.0))
        if self.bin_noise_sd is not None:
            return scale * float(self.bin_noise_sd)
        return scale * float(self.residual_sd.get(labels, 0.0))

    def predictive(self) -> SessionFit | None:
        """The uncalibrated interval as a fit with no data (zero curve, the prior's
        covariance), or None when the prior was written without it."""
        if UNCALIBRATED not in self.residual_sd:
            return None
        k = 2 * len(self.knots)
        return SessionFit(
            knots=tuple(self.knots),
            weights=(0.0,) * k,
            cov=tuple(tuple(float(v) for v in r) for r in self.covariance()),
            residual_sd=float(self.residual_sd[UNCALIBRATED]),
            labels=UNCALIBRATED,
            n_rows=0,
            n_bins=0,
            cov_scale=float(self.interval_scale.get(UNCALIBRATED, 1.0)),
        )

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "knots": list(self.knots),
            "curve_sd": self.curve_sd,
            "direction_sd": self.direction_sd,
            "bin_width": self.bin_width,
            "residual_sd": dict(self.residual_sd),
        }
        if self.knot_sd is not None:
            out["knot_sd"] = list(self.knot_sd)
        if self.interval_scale:
            out["interval_scale"] = dict(self.interval_scale)
        if self.bin_noise_sd is not None:
            out["bin_noise_sd"] = self.bin_noise_sd
        if self.direction_knot_sd is not None:
            out["direction_knot_sd"] = list(self.direction_knot_sd)
        if self.noise_scale:
            out["noise_scale"] = dict(self.noise_scale)
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SessionPrior:
        """Read :meth:`to_json`; the keys added later (``knot_sd``, ``interval_scale``,
        ``bin_noise_sd``, ``direction_knot_sd``, ``noise_scale``) are optional, so older
        artifacts keep their estimates and intervals."""
        for key in ("knot_sd", "direction_knot_sd"):
            values = data.get(key)
            if values is not None and len(values) != len(data["knots"]):
                raise ValueError(
                    f"session_calibration_prior.{key}: {len(values)} values for "
                    f"{len(data['knots'])} knots"
                )
        knot_sd, direction_knot_sd = data.get("knot_sd"), data.get("direction_knot_sd")
        noise = data.get("bin_noise_sd")
        scales = {str(k): float(v) for k, v in (data.get("noise_scale") or {}).items()}
        for mode, v in scales.items():
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"session_calibration_prior.noise_scale.{mode}: {v} (want > 0)")
        return cls(
            tuple(float(v) for v in data["knots"]), float(data["curve_sd"]),
            float(data["direction_sd"]), float(data["bin_width"]),
            {str(k): float(v) for k, v in data["residual_sd"].items()},
            None if knot_sd is None else tuple(float(v) for v in knot_sd),
            {str(k): float(v) for k, v in (data.get("interval_scale") or {}).items()},
            None if noise is None else float(noise),
            None if direction_knot_sd is None else tuple(float(v) for v in direction_knot_sd),
            scales,
        )  # fmt: skip


def design(m: ArrayLike, direction: ArrayLike, knots: ArrayLike) -> NDArray[np.float64]:
    """Rows ``[h_1(m) .. h_K(m), d h_1(m) .. d h_K(m)]`` of the session model (a non-finite
    direction counts as 0)."""
    h = hat_basis(m, knots)
    d = np.broadcast_to(np.asarray(direction, np.float64), (h.shape[0],)).reshape(-1, 1)
    return np.hstack([h, np.where(np.isfinite(d), d, 0.0) * h])


def _one_loop_width(
    weights: tuple[float, ...], cov: tuple[tuple[float, ...], ...], n_knots: int
) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]:
    """A fit written with one direction weight (``K + 1`` values) as ``2 K``: the hats sum to
    one over the knots' range, so ``d w_d`` is ``d sum_k w_d h_k``, the same estimate and
    interval."""
    t = np.zeros((2 * n_knots, n_knots + 1))
    t[:n_knots, :n_knots] = np.eye(n_knots)
    t[n_knots:, n_knots] = 1.0
    w = t @ np.asarray(weights, np.float64)
    c = t @ np.asarray(cov, np.float64) @ t.T
    return tuple(float(v) for v in w), tuple(tuple(float(v) for v in r) for r in c)


@dataclass(frozen=True)
class SessionFit:
    """The posterior of the session's curve: weights, covariance, what it was fitted on.

    ``cov_scale`` scales the curve's std in the interval (:attr:`SessionPrior.interval_scale`;
    1 in fits written before it)."""

    knots: tuple[float, ...]
    weights: tuple[float, ...]
    cov: tuple[tuple[float, ...], ...]
    residual_sd: float
    labels: str
    n_rows: int
    n_bins: int
    cov_scale: float = 1.0

    def __post_init__(self) -> None:
        k = len(self.knots)
        if len(self.weights) == k + 1 and k > 1:  # written with one loop width
            weights, cov = _one_loop_width(self.weights, self.cov, k)
            object.__setattr__(self, "weights", weights)
            object.__setattr__(self, "cov", cov)
        if len(self.weights) != 2 * k or len(self.cov) != 2 * k:
            raise ValueError(
                f"session fit: {len(self.weights)} weights and a {len(self.cov)}-row covariance "
                f"for {k} knots (want {2 * k})"
            )

    def to_json(self) -> dict[str, Any]:
        return {
            "knots": list(self.knots),
            "weights": list(self.weights),
            "cov": [list(r) for r in self.cov],
            "residual_sd": self.residual_sd,
            "labels": self.labels,
            "n_rows": self.n_rows,
            "n_bins": self.n_bins,
            "cov_scale": self.cov_scale,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SessionFit:
        return cls(
            tuple(float(v) for v in data["knots"]),
            tuple(float(v) for v in data["weights"]),
            tuple(tuple(float(v) for v in r) for r in data["cov"]),
            float(data["residual_sd"]), str(data["labels"]), int(data["n_rows"]),
            int(data["n_bins"]), float(data.get("cov_scale", 1.0)),
        )  # fmt: skip

    def apply(self, value: ArrayLike, net_std: ArrayLike, direction: ArrayLike = 0.0):
        """Calibrated value and std: the posterior predictive of ``y`` at the deployed ``value``.

        ``net_std`` is the deployed network's own std (without its unseen-session shift, which
        the residual of the calibrated model replaces); ``direction`` the loading direction.
        """
        v = np.asarray(value, np.float64)
        shape = v.shape
        x = design(v.ravel(), np.broadcast_to(direction, shape).ravel(), self.knots)
        w = np.asarray(self.weights)
        cov = np.asarray(self.cov)
        var = self.cov_scale**2 * np.einsum("ij,jk,ik->i", x, cov, x) + self.residual_sd**2
        var = var + np.square(np.broadcast_to(np.asarray(net_std, np.float64), shape).ravel())
        out = v.ravel() + x @ w
        if shape == ():
            return float(out[0]), float(np.sqrt(var[0]))
        return out.reshape(shape), np.sqrt(var).reshape(shape)


def binned(
    pred: ArrayLike, observed: ArrayLike, direction: ArrayLike, width: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Mean ``pred``, direction and ``observed - pred`` per bin of ``pred`` and direction."""
    p = np.asarray(pred, np.float64).ravel()
    y = np.asarray(observed, np.float64).ravel()
    d = np.broadcast_to(np.asarray(direction, np.float64), p.shape)
    ok = np.isfinite(p) & np.isfinite(y)
    p, r, d = p[ok], y[ok] - p[ok], np.where(np.isfinite(d[ok]), np.sign(d[ok]), 0.0)
    if p.size == 0:
        return np.empty(0), np.empty(0), np.empty(0)
    key = np.floor(p / max(width, 1e-12)).astype(np.int64) * 3 + (d.astype(np.int64) + 1)
    _, inv = np.unique(key, return_inverse=True)
    n = np.bincount(inv).astype(np.float64)
    return np.bincount(inv, p) / n, np.bincount(inv, d) / n, np.bincount(inv, r) / n


def pose_groups(
    pred: ArrayLike, observed: ArrayLike, direction: ArrayLike, width: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Mean ``pred``, direction and ``observed - pred`` per known pose (one value of
    ``observed`` and one direction), and the variance of each group's mean residual.

    Without a camera every known row sits at one pose, where the truth is constant while the
    estimate scatters with the session's sensor noise; binned by ``pred`` that scatter would
    read as a slope of the session's curve (``observed - pred`` falls as ``pred`` rises), so the
    rows of a pose are one observation, at their mean estimate. Their scatter, over the number
    of ``width`` bins they span (neighbouring frames share their error), is the variance that
    observation adds.
    """
    p = np.asarray(pred, np.float64).ravel()
    y = np.asarray(observed, np.float64).ravel()
    d = np.broadcast_to(np.asarray(direction, np.float64), p.shape)
    ok = np.isfinite(p) & np.isfinite(y)
    p, y, d = p[ok], y[ok], np.where(np.isfinite(d[ok]), np.sign(d[ok]), 0.0)
    if p.size == 0:
        return np.empty(0), np.empty(0), np.empty(0), np.empty(0)
    keys = np.stack([y, d], axis=1)
    groups, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    n = np.bincount(inv).astype(np.float64)
    m = np.bincount(inv, p) / n
    r = np.bincount(inv, y - p) / n
    var = np.bincount(inv, np.square(p - m[inv])) / n
    cells = np.floor(p / max(width, 1e-12)).astype(np.int64)
    spans = np.array([np.unique(cells[inv == g]).size for g in range(groups.shape[0])])
    return m, groups[:, 1].copy(), r, var / np.maximum(spans, 1)


def fit_session(
    pred: ArrayLike,
    observed: ArrayLike,
    prior: SessionPrior,
    labels: str,
    direction: ArrayLike = 0.0,
    noise_sd: float | None = None,
) -> SessionFit:
    """Posterior of the session's curve from the routine's rows.

    Parameters
    ----------
    pred
        The deployed model's estimate on each routine row.
    observed
        What is known there: the camera label (``labels="camera"``), or the value physics
        fixes (``"none"``); NaN where nothing is known.
    prior
        The target's :class:`SessionPrior` (from the artifact).
    direction
        The loading direction on each row (+1 / -1).
    noise_sd
        Std of one bin's mean about the session's curve; default the prior's
        (:meth:`SessionPrior.noise_sd`).
    """
    if labels not in LABEL_MODES:
        raise ValueError(f"labels: must be one of {LABEL_MODES}, got {labels!r}")
    residual = float(prior.residual_sd.get(labels, 0.0))
    sd = float(noise_sd if noise_sd is not None else max(prior.noise_sd(labels), 1e-6))
    if labels == "camera":
        p_bin, d_bin, r_bin = binned(pred, observed, direction, prior.bin_width)
        var_bin = np.full(p_bin.shape, sd**2)
    else:
        p_bin, d_bin, r_bin, scatter = pose_groups(pred, observed, direction, prior.bin_width)
        var_bin = sd**2 + scatter
    n_rows = int(np.sum(np.isfinite(np.asarray(observed, np.float64))))
    x = design(p_bin, d_bin, prior.knots)
    # In the bins' space: the prior's covariance is singular for one loop width (every v_k
    # the same draw), and a few dozen bins make a small system.
    s0 = prior.covariance()
    gain = np.linalg.solve(x @ s0 @ x.T + np.diag(var_bin), x @ s0)
    mean = gain.T @ r_bin
    cov = s0 - s0 @ x.T @ gain
    cov = 0.5 * (cov + cov.T)
    return SessionFit(
        knots=tuple(prior.knots),
        weights=tuple(float(v) for v in mean),
        cov=tuple(tuple(float(v) for v in r) for r in cov),
        residual_sd=residual,
        labels=labels,
        n_rows=n_rows,
        n_bins=int(p_bin.size),
        cov_scale=float(prior.interval_scale.get(labels, 1.0)),
    )


def stall_reason(flexor_reached_mm: float, top_deg: float, finger: Any = None) -> str | None:
    """Why the routine counts as stalled (the flexor short of ``MIN_TRAVEL_FRACTION`` of the
    travel the routine's top commands), or None."""
    _, flexor_mm, _ = tendon_commands_from_total(top_deg, finger)
    if flexor_reached_mm >= MIN_TRAVEL_FRACTION * float(flexor_mm):
        return None
    return (
        f"motor stall during the calibration routine (flexor reached "
        f"{flexor_reached_mm:.2f} mm of the {float(flexor_mm):.2f} mm commanded)"
    )


def known_values(
    target: str, phase: ArrayLike, labels: str, camera: ArrayLike | None = None
) -> NDArray[np.float64]:
    """What the routine tells about ``target`` at each row: NaN where nothing is known.

    Without a camera, the routine's rest is the one pose physics fixes: the finger straight
    (every joint against its 0 deg stop, the total 0) and the tip free (no force).
    """
    ph = np.asarray(phase).astype(str)
    if labels == "camera":
        if camera is None:
            raise ValueError("labels='camera' needs the camera labels")
        out = np.asarray(camera, np.float64).copy()
        out[~np.isin(ph, ROUTINE_PHASES)] = np.nan
        return out
    out = np.full(ph.shape, np.nan)
    if target.startswith("theta_") or target == "force_n":
        out[ph == ROUTINE_PHASES[0]] = 0.0
    return out
