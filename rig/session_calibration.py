"""Session calibration: a Bayesian update of a deployed model to the session the rig is in.

Each mounting of the finger differs a little (moment arms, pre-tension, the joints' split,
the fibre's seating). The deployed estimate ``m(x)`` is kept and two session parameters are
learned on the routine the session starts with: an offset ``a`` and a gain change ``c``,

    y = m + a + c (m - m0) + e,

with the deployed model as their prior (``a ~ N(0, offset_sd^2)``, ``c ~ N(0, gain_sd^2)``, the
spread the training sessions showed, :func:`prior_from_sessions`). The routine's rows are
averaged in bins of ``m`` first, since neighbouring frames of one slow ramp share their error:
each bin is one observation with the residual's std, not ``n`` independent ones. With camera
labels every bin observes ``y``; without a camera only the routine's rest is known (every
joint at 0 deg, nothing touching the tip), which fixes the offset and leaves the gain to its
prior. The update is linear-Gaussian, closed form, and with no data it returns the prior: the
calibrated model equals the deployed one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: How the routine is labelled: the Kinect's joint angles, or only what physics fixes.
LABEL_MODES = ("camera", "none")
#: Phases of the routine, as align names them (the session's first rest and the close/release).
ROUTINE_PHASES = ("rest[0]", "calibrate[1]")
#: Smallest prior std kept, so a prior learned on few sessions never forbids an update.
MIN_PRIOR_SD = {"offset": 0.05, "gain": 0.01}


@dataclass(frozen=True)
class SessionPrior:
    """How far sessions move a target: the update's prior and its residual after calibration.

    ``residual_sd`` is per label mode: the error the calibrated model still makes on the rest of
    a session beyond the network's std, sized for 95 % coverage on the training sessions.
    """

    offset_sd: float
    gain_sd: float
    centre: float
    bin_width: float
    residual_sd: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SessionPrior:
        return cls(
            float(data["offset_sd"]), float(data["gain_sd"]), float(data["centre"]),
            float(data["bin_width"]), {str(k): float(v) for k, v in data["residual_sd"].items()},
        )  # fmt: skip


@dataclass(frozen=True)
class SessionFit:
    """The posterior of ``(a, c)``: mean and covariance, and what it was fitted on."""

    offset: float
    gain: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    centre: float
    residual_sd: float
    labels: str
    n_rows: int
    n_bins: int

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["cov"] = [list(r) for r in self.cov]
        return d

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SessionFit:
        cov = data["cov"]
        return cls(
            float(data["offset"]), float(data["gain"]),
            ((float(cov[0][0]), float(cov[0][1])), (float(cov[1][0]), float(cov[1][1]))),
            float(data["centre"]), float(data["residual_sd"]), str(data["labels"]),
            int(data["n_rows"]), int(data["n_bins"]),
        )  # fmt: skip

    def apply(self, value: ArrayLike, net_std: ArrayLike) -> tuple[Any, Any]:
        """Calibrated value and std: the posterior predictive of ``y`` at the deployed ``value``.

        ``net_std`` is the deployed network's own std (without its unseen-session shift,
        which the residual of the calibrated model replaces).
        """
        v = np.asarray(value, dtype=np.float64)
        d = v - self.centre
        (caa, cac), (_, ccc) = self.cov
        g = 1.0 + self.gain
        var = (
            (g * np.asarray(net_std, np.float64)) ** 2
            + caa + 2.0 * cac * d + ccc * d * d + self.residual_sd**2
        )  # fmt: skip
        out = v + self.offset + self.gain * d
        if out.ndim == 0:
            return float(out), float(np.sqrt(var))
        return out, np.sqrt(var)


def binned(
    pred: ArrayLike, observed: ArrayLike, width: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean ``pred`` and mean ``observed - pred`` per bin of ``pred`` (finite rows only)."""
    p = np.asarray(pred, np.float64)
    y = np.asarray(observed, np.float64)
    ok = np.isfinite(p) & np.isfinite(y)
    p, r = p[ok], y[ok] - p[ok]
    if p.size == 0:
        return np.empty(0), np.empty(0)
    key = np.floor(p / max(width, 1e-12)).astype(np.int64)
    _, inv = np.unique(key, return_inverse=True)
    n = np.bincount(inv).astype(np.float64)
    return np.bincount(inv, p) / n, np.bincount(inv, r) / n


def fit_session(
    pred: ArrayLike,
    observed: ArrayLike,
    prior: SessionPrior,
    labels: str,
    noise_sd: float | None = None,
) -> SessionFit:
    """Posterior of the session's offset and gain from the routine's rows.

    Parameters
    ----------
    pred
        The deployed model's estimate on each routine row.
    observed
        What is known there: the camera label (``labels="camera"``), or the value physics
        fixes (``"none"``: rows where it is not known are NaN).
    prior
        The target's :class:`SessionPrior` (from the artifact).
    noise_sd
        Std of one bin's mean residual about the session's line; default the prior's residual
        for ``labels``.
    """
    if labels not in LABEL_MODES:
        raise ValueError(f"labels: must be one of {LABEL_MODES}, got {labels!r}")
    residual = float(prior.residual_sd.get(labels, 0.0))
    sd = float(noise_sd if noise_sd is not None else max(residual, 1e-6))
    p_bin, r_bin = binned(pred, observed, prior.bin_width)
    n_rows = int(np.sum(np.isfinite(np.asarray(observed, np.float64))))
    # Normal equations of the linear-Gaussian model with the prior as two pseudo-observations.
    x = np.column_stack([np.ones_like(p_bin), p_bin - prior.centre])
    prec = np.diag(
        [
            1.0 / max(prior.offset_sd, MIN_PRIOR_SD["offset"]) ** 2,
            1.0 / max(prior.gain_sd, MIN_PRIOR_SD["gain"]) ** 2,
        ]
    )
    a = prec + x.T @ x / sd**2
    b = x.T @ r_bin / sd**2
    cov = np.linalg.inv(a)
    mean = cov @ b
    return SessionFit(
        offset=float(mean[0]),
        gain=float(mean[1]),
        cov=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
        centre=prior.centre,
        residual_sd=residual,
        labels=labels,
        n_rows=n_rows,
        n_bins=int(p_bin.size),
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
