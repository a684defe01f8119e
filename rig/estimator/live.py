"""One target live: :class:`LiveEstimator` and the :class:`Estimate` it returns.

``LiveEstimator.load("models/<target>/latest")`` verifies the artifact; ``est.estimate(**inputs)``
(every name in ``est.reads``) or ``est.step(now_s)`` (raw readings through ``est.front_end``)
returns value, std, valid and reason, and never raises. The door checks every input (missing,
no number, masked, non-finite), then the validity rules apply (training range, staleness, the
labels' range); the scalar fast path (:mod:`rig.estimator.scalar_path`) gives the same numbers.
See docs/artifacts.md ("Loading on the rig", "Validity rules", "The scalar fast path").
"""

from __future__ import annotations

import math
import operator
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rig.config import FingerConfig, from_dict
from rig.estimator.artifact import MANIFEST, Artifact, ArtifactError, load_artifact, sha256_file
from rig.estimator.front_end import StreamingFrontEnd
from rig.estimator.mlp import PreparedMLP
from rig.estimator.scalar_path import (
    SCALAR_TYPES,
    ScalarFit,
    ScalarPrior,
    make_scalar_estimate,
    picker,
)
from rig.estimator.session_calibration import SessionFit, SessionPrior
from rig.features import KinematicPrior, make_prior

__all__ = ["DEFAULT_VALIDITY", "THESIS_INPUTS", "Estimate", "LiveEstimator", "UncalibratedEstimate"]

THESIS_INPUTS = ("flexor_mm", "extensor_mm", "intensity_ratio")

#: Defaults when an artifact records no validity rules (docs/artifacts.md, Validity rules).
DEFAULT_VALIDITY = {"range_margin_fraction": 0.05, "std_widen_per_unit": 10.0, "stale_after_s": 0.1}


_le = operator.le


class Estimate(NamedTuple):
    """One estimate (floats, bool, str) or many (arrays of the inputs' broadcast shape)."""

    value: Any
    std: Any
    valid: Any
    reason: Any
    #: True only on an :class:`UncalibratedEstimate`.
    uncalibrated = False


class UncalibratedEstimate(Estimate):
    """An estimate of a target a session's bank runs on its base version: the session named at
    load had no calibrated version of it (``load_all(session=..., allow_uncalibrated=True)``).
    Equal to an :class:`Estimate` of the same fields; ``uncalibrated`` is True."""

    __slots__ = ()
    uncalibrated = True


#: ``Estimate`` without the generated ``__new__`` (half the cost on the scalar path).
_new_estimate = tuple.__new__


class LiveEstimator:
    """Estimates one target from the rig's features, with uncertainty and a validity flag.

    Parameters
    ----------
    artifact
        A verified artifact (:func:`rig.estimator.artifact.load_artifact`).
    range_margin_fraction, std_widen_per_unit, stale_after_s
        Override the artifact's validity rules (docs/artifacts.md, Validity rules).
    """

    def __init__(
        self,
        artifact: Artifact,
        *,
        range_margin_fraction: float | None = None,
        std_widen_per_unit: float | None = None,
        stale_after_s: float | None = None,
    ) -> None:
        self.artifact = artifact
        rules = {**DEFAULT_VALIDITY, **artifact.meta.get("validity", {})}
        for key, value in (
            ("range_margin_fraction", range_margin_fraction),
            ("std_widen_per_unit", std_widen_per_unit),
            ("stale_after_s", stale_after_s),
        ):
            if value is not None:
                rules[key] = value
        self.range_margin_fraction = float(rules["range_margin_fraction"])
        self.std_widen_per_unit = float(rules["std_widen_per_unit"])
        self.stale_after_s = float(rules["stale_after_s"])
        self.inputs = artifact.inputs
        self.target = artifact.target
        self.unit = artifact.output_unit
        self.version = artifact.version
        #: The session a bank was asked for when this target had no version calibrated to it
        #: (``allow_uncalibrated``); None otherwise.
        self.uncalibrated_session: str | None = None
        try:
            self.manifest_sha256: str | None = sha256_file(Path(artifact.path) / MANIFEST)
        except OSError:  # an artifact built in memory
            self.manifest_sha256 = None
        self.front_end = StreamingFrontEnd.from_artifact(artifact)
        self._k = PreparedMLP(artifact.params)
        self._lo, self._span = self._k.lo, self._k.span
        self._hi = [float(v) for v in artifact.params["x_max"]]
        #: How far past the range an input stays valid, per input (a share of its training span).
        self._range_margin = [self.range_margin_fraction * span for span in self._span]
        #: Where the inputs were checked against labels (``checked_range``): the training
        #: range, widened for a calibrated version by the inputs its routine's labels covered.
        self.checked_range = _checked_range(artifact, self._lo, self._hi)
        self._checked_lo = [lo for lo, _ in self.checked_range]
        self._checked_hi = [hi for _, hi in self.checked_range]
        #: ``given -> tuple(given[n] for n in self.inputs)`` at C speed (KeyError if missing).
        self._pick = picker(self.inputs)
        self.prior = _prior_from_meta(artifact)
        #: The training labels' range ``(lo, hi)`` (``model.json`` ``output``), or None where
        #: the artifact does not record it; an estimate beyond it by more than the margin is
        #: invalid.
        self.output_range = _output_range(artifact, self.prior is not None)
        self.session_shift_std = float(artifact.meta.get("session_shift_std") or 0.0)
        weight = artifact.meta.get("correction_weight")
        self.correction_weight = 1.0 if weight is None else float(weight)
        #: How far beyond the labels' range an estimate stays valid (``output_margin``).
        self.output_margin = 0.0
        self._out_lo, self._out_hi = -math.inf, math.inf
        if self.output_range is not None:
            lo, hi = self.output_range
            self.output_margin = self._output_margin(hi - lo)
            self._out_lo, self._out_hi = lo - self.output_margin, hi + self.output_margin
        #: Network estimate -> final estimate (prior, weight, session shift or the session's
        #: calibration) for scalars; None without any of them. The bank's path for inputs
        #: the fast path does not take (:class:`rig.estimator.EstimatorBank`).
        self._adjust_scalar: Any = None
        calibration = artifact.meta.get("session_calibration")
        #: The session fit this estimator is adapted with (``pipeline.calibrate`` or
        #: :meth:`adapt`), or None: the deployed model, uncalibrated for its session.
        self.calibration: SessionFit | None = None
        session_prior = self.session_prior
        #: The uncalibrated interval (the session curve's prior predictive), or None for
        #: artifacts that record only the constant ``session_shift_std``.
        self.interval: SessionFit | None = session_prior.predictive() if session_prior else None
        if calibration:
            self.adapt(SessionFit.from_json(calibration["fit"]))
        else:
            self._install()

    def _install(self) -> None:
        """Make this instance's ``estimate`` (:meth:`_install_paths`), marking every estimate
        of a target a session's bank runs uncalibrated (:class:`UncalibratedEstimate`)."""
        self._install_paths()
        if self.uncalibrated:
            self.estimate = _marking(self.estimate)  # type: ignore[method-assign]

    def version_record(self) -> dict[str, Any]:
        """What this estimator runs: ``{"path", "version", "manifest_sha256", "session",
        "labels"}`` (:meth:`EstimatorBank.versions`)."""
        cal = self.artifact.meta.get("session_calibration") or {}
        return {
            "path": str(self.artifact.path),
            "version": self.version,
            "manifest_sha256": self.manifest_sha256,
            "session": cal.get("session"),
            "labels": cal.get("labels"),
        }

    @property
    def uncalibrated(self) -> bool:
        """True when a session's bank runs this target on its base version (no version
        calibrated to that session, ``allow_uncalibrated``) and it was not adapted since."""
        return self.uncalibrated_session is not None and self.calibration is None

    def _install_paths(self) -> None:
        """Make this instance's ``estimate``: the general path (:meth:`_general`: the inputs'
        door, the network, the prior, shift and calibration wrappers where the estimator has
        them, the output's checks) with the scalar fast path in front
        (:mod:`rig.estimator.scalar_path`), and the pieces the bank's fast path reads per target
        (``_final`` at every call, so adapting an estimator in a bank counts)."""
        # Adapted: the session's posterior; otherwise the uncalibrated interval (the session
        # curve's prior predictive: zero curve, so the deployed value) where the artifact has it.
        fit = self.calibration if self.calibration is not None else self.interval
        weight = self.correction_weight if self.prior is not None else 1.0
        shift_std = 0.0 if fit is not None else self.session_shift_std
        adjusted = fit is not None or self.prior is not None or shift_std > 0.0
        # What the network, the prior and the session fit read (the fit: the direction).
        read = [*self.inputs, *(self.prior.inputs if self.prior is not None else ())]
        read += ["direction"] if fit is not None else []
        #: Every input the estimate reads, the network's first: a missing one is invalid.
        self.reads = tuple(dict.fromkeys(read))
        self._others = self.reads[len(self.inputs) :]
        self._pick_reads = picker(self.reads)
        chain: Any = self._net
        self._adjust_scalar = None
        if adjusted:
            chain, adjust = _adjusted(chain, self.prior, shift_std, weight)
            if fit is not None:
                chain, adjust = _calibrated(chain, fit), _calibrated_adjust(adjust, fit)
            self._adjust_scalar = adjust
        #: ``(values by name, age_s) -> Estimate`` after the door, before the output's checks.
        self._chain = chain
        general = self._general
        #: The network reaches the estimate (a prior with weight 0 is the prior alone).
        self._use_network = self.prior is None or weight != 0.0
        #: The prior on this estimator's input tuple, and the valid scalar estimate's last step;
        #: None where the fast path does not apply (a prior reading an input the network does
        #: not take, a session fit of fewer than two knots): the general path only.
        self._scalar_prior: ScalarPrior | None = None
        #: ``(adjusted, weight, shift_var, ScalarFit or None)``: the fast path's last step
        #: (:func:`rig.estimator.scalar_path.make_scalar_estimate`).
        self._final: tuple[bool, float, float, ScalarFit | None] | None = None
        public = LiveEstimator.estimate.__get__(self)
        pos = {n: i for i, n in enumerate(self.inputs)}
        if self.prior is not None:
            if not all(n in pos for n in self.prior.inputs):
                self.estimate = public  # type: ignore[method-assign]
                return
            self._scalar_prior = ScalarPrior(self.prior, [pos[n] for n in self.prior.inputs])
        if fit is not None and len(fit.knots) < 2:
            self.estimate = public  # type: ignore[method-assign]
            return
        scalar_fit = None if fit is None else ScalarFit(fit)
        self._final = (adjusted, weight, shift_std**2, scalar_fit)
        self.estimate = make_scalar_estimate(  # type: ignore[method-assign]
            self._k,
            self.reads,
            len(self.inputs),
            self._lo,
            self._hi,
            self.stale_after_s,
            self._scalar_prior,
            self._use_network,
            self._final,
            (self._out_lo, self._out_hi),
            general,
            Estimate,
        )

    def adapt(self, fit: SessionFit) -> None:
        """Calibrate this estimator to its session in memory
        (:mod:`rig.estimator.session_calibration`): the session's curve on top of the deployed
        estimate, its residual in place of the unseen-session shift."""
        self.calibration = fit
        self._install()

    @property
    def session_prior(self) -> SessionPrior | None:
        """How far sessions move this target (the prior of a calibration), if recorded."""
        data = self.artifact.meta.get("session_calibration_prior")
        return SessionPrior.from_json(data) if data else None

    @property
    def calibrated(self) -> bool:
        """True when this estimator was adapted to the session it runs in."""
        return self.calibration is not None

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        expect_inputs: list[str] | tuple[str, ...] | None = None,
        *,
        expect_target: str | None = None,
        **rules: float,
    ) -> LiveEstimator:
        """Verify and load ``models/<target>/<version>`` (or ``.../latest``).

        ``expect_target`` is the target the caller needs; a model of another is refused.

        Raises
        ------
        rig.estimator.artifact.ArtifactError
            If the artifact fails verification (this is a start-up check, not the loop).
        """
        return cls(load_artifact(path, expect_inputs, expect_target), **rules)

    # ---------------------------------------------------------------------- estimate
    def estimate(self, *args: Any, age_s: Any = None, **inputs: Any) -> Estimate:
        """Estimate the target from the current inputs, given by name; never raises.

        Parameters
        ----------
        **inputs
            The inputs by name (``est.inputs``; with a prior or a session fit, ``est.reads``):
            scalars or arrays, broadcast together. Names the model does not read are ignored;
            a missing one makes the estimate invalid with the reason.
        *args
            The thesis's three inputs (``flexor_mm, extensor_mm, intensity_ratio``) by position,
            kept for the thesis's models; more than three, or one given both ways, is invalid.
        age_s
            Seconds since the inputs were sampled (scalar or array); ``None``: not checked.

        Returns
        -------
        Estimate
            Floats, bool and str for scalar inputs; arrays of the broadcast shape otherwise.
            Without a value (value NaN) the std is inf.
        """
        return self._general(args, inputs, age_s)

    def _general(self, args: tuple[Any, ...], given: dict[str, Any], age_s: Any) -> Estimate:
        """The general path: positional inputs by name, the door (every read input present and
        a real number), the chain, then the output's checks; never raises."""
        try:
            if args:
                given, error = _by_name(args, given)
                if error:
                    return self._fail(given, error)
            missing = [n for n in self.reads if n not in given]
            if missing:
                return self._fail(given, f"missing input {', '.join(repr(m) for m in missing)}")
            values: dict[str, Any] = {}
            masks: dict[str, Any] = {}
            bad = []
            for name in self.reads:
                v, problem = _door(given[name])
                if problem is not None:
                    bad.append(_kind_reason(name, problem))
                elif v is not None:  # a masked array: its masked elements as NaN
                    values[name], masks[name] = v
                else:
                    values[name] = given[name]
            if age_s is not None:
                a, problem = _door(age_s)
                if problem is not None:
                    bad.append(_kind_reason("age_s", problem))
                elif a is not None:
                    age_s = a[0]
            if bad:
                return self._fail(given, "; ".join(bad))
            e = self._settle(self._chain(values, age_s))
            return _masked(e, masks) if masks else e
        except Exception as exc:  # the loop must go on: report, never raise
            return Estimate(math.nan, math.inf, False, f"estimator error: {exc}")

    def _settle(self, e: Estimate) -> Estimate:
        """The output's checks on the chain's estimate: no value means std inf and invalid, a
        value beyond the training labels' range (and margin) is invalid with the reason."""
        value = e.value
        if isinstance(value, float):
            if not math.isfinite(value):
                return Estimate(math.nan, math.inf, False, e.reason or "no finite estimate")
            if self._out_lo <= value <= self._out_hi:
                return e
            reason = self._output_reason(value)
            return Estimate(value, e.std, False, f"{e.reason}; {reason}" if e.reason else reason)
        value = np.asarray(value, np.float64)
        none = ~np.isfinite(value)
        out = ~none & ~((value >= self._out_lo) & (value <= self._out_hi))
        if not (none.any() or out.any()):
            return e
        std = np.array(e.std, np.float64, copy=True)
        valid = np.array(e.valid, bool, copy=True)
        reason = np.array(e.reason, object, copy=True)
        std[none] = np.inf
        valid[none | out] = False
        value = np.where(none, np.nan, value)
        for idx in zip(*np.nonzero(none & (reason == "")), strict=True):
            reason[idx] = "no finite estimate"
        for idx in zip(*np.nonzero(out), strict=True):
            text = self._output_reason(float(value[idx]))
            reason[idx] = f"{reason[idx]}; {text}" if reason[idx] else text
        if value.shape == ():
            return Estimate(float(value), float(std), bool(valid), str(reason[()]))
        return Estimate(value, std, valid, reason.astype(str))

    def _output_margin(self, span: float) -> float:
        """``range_margin_fraction`` of the labels' span, or four times the estimate's noise
        (the network's, times the weight, and the session shift, in quadrature) where that
        is wider: a fitted model's own training rows scatter that far past the labels."""
        weight = self.correction_weight if self.prior is not None else 1.0
        noise = weight * math.sqrt(self._k.noise_var) * self._k.half
        return max(
            self.range_margin_fraction * span, 4.0 * math.hypot(noise, self.session_shift_std)
        )

    def _output_reason(self, value: float) -> str:
        lo, hi = self.output_range or (math.nan, math.nan)
        return (
            f"out of training label range: {self.target}={value:.4g} not in [{lo:.4g}, "
            f"{hi:.4g}] +- {self.output_margin:.3g}"
        )

    def _fail(self, given: dict[str, Any], reason: str) -> Estimate:
        """Invalid, no value (NaN, std inf), in the shape of the inputs the model reads."""
        try:
            shapes = [np.shape(given[n]) for n in self.reads if n in given]
            shape = np.broadcast_shapes(*shapes) if shapes else ()
        except Exception:  # ragged, or shapes that do not broadcast: one answer
            shape = ()
        if shape == ():
            return Estimate(math.nan, math.inf, False, reason)
        return Estimate(
            np.full(shape, np.nan), np.full(shape, np.inf), np.zeros(shape, bool),
            np.full(shape, reason),
        )  # fmt: skip

    def _net(self, given: dict[str, Any], age_s: Any) -> Estimate:
        """The network's estimate with the input rules (every read input finite), from the
        inputs by name (present and numeric: the door's)."""
        values = self._pick_reads(given)
        if SCALAR_TYPES.issuperset(map(type, values)) and (
            age_s is None or type(age_s) in SCALAR_TYPES
        ):
            d = len(self.inputs)
            for j in range(d, len(values)):
                if not math.isfinite(values[j]):
                    return Estimate(math.nan, math.inf, False, f"non-finite input {self.reads[j]}")
            return self._scalar(values[:d] if self._others else values, age_s)
        return self._array(values, age_s)

    def _scalar(self, values: tuple[float, ...], age_s: float | None) -> Estimate:
        k = self._k
        z, z_neg = k.z, k.z_neg
        for j, v in enumerate(values):
            if not math.isfinite(v):  # never into the network: NaN warns and spreads
                return Estimate(math.nan, math.inf, False, f"non-finite input {self.inputs[j]}")
            z[j] = v
            z_neg[j] = -v
        out, var = k.evaluate()
        return self._net_estimate(values, out, var, age_s)

    def _net_estimate(
        self, values: tuple[float, ...], out: float, var: float, age_s: float | None
    ) -> Estimate:
        """The network's scalar estimate from its scaled output and variance at ``values``:
        the validity rules (docs/artifacts.md; no prior, no session shift)."""
        # Inside the training range on every input (NaN fails this too), compared in C.
        if not (all(map(_le, self._lo, values)) and all(map(_le, values, self._hi))):
            return self._net_checked(values, out, var, age_s)
        k = self._k
        value = (out + 1.0) * k.half + k.y_min
        std = math.sqrt(var) * k.half
        if age_s is not None and not age_s <= self.stale_after_s:
            return _new_estimate(Estimate, (value, std, False, self._stale_reason(age_s)))
        return _new_estimate(Estimate, (value, std, True, ""))

    def _net_checked(
        self, values: tuple[float, ...], out: float, var: float, age_s: float | None
    ) -> Estimate:
        """:meth:`_net_estimate` for inputs outside the training range or not finite."""
        k = self._k
        excess = 0.0
        reasons = []
        for j, v in enumerate(values):
            if not math.isfinite(v):
                return Estimate(math.nan, math.inf, False, f"non-finite input {self.inputs[j]}")
            v = float(v)  # float32 arithmetic would widen the std off the array path's float64
            e = abs(2.0 * (v - self._lo[j]) / self._span[j] - 1.0) - 1.0
            if e > 0.0:
                excess = max(excess, e)
                if self._unchecked(j, v):
                    reasons.append(self._range_reason(j, v))
        value = (out + 1.0) * k.half + k.y_min
        std = math.sqrt(var) * k.half * (1.0 + self.std_widen_per_unit * excess)
        if age_s is not None and not age_s <= self.stale_after_s:
            reasons.append(self._stale_reason(age_s))
        if reasons:
            return Estimate(value, std, False, "; ".join(reasons))
        return Estimate(value, std, True, "")

    def _stale_reason(self, age_s: float) -> str:
        return f"stale input: {age_s:.3f} s old (limit {self.stale_after_s} s)"

    def _unchecked(self, j: int, v: float) -> bool:
        """Input ``j`` at ``v`` lies beyond where it was checked by more than the margin (a
        share of the training span)."""
        margin = self._range_margin[j]
        return not self._checked_lo[j] - margin <= v <= self._checked_hi[j] + margin

    def _range_reason(self, j: int, v: float) -> str:
        lo, hi, margin = self._checked_lo[j], self._checked_hi[j], self._range_margin[j]
        return (
            f"out of training range: {self.inputs[j]}={v:.4g} not in "
            f"[{lo:.4g}, {hi:.4g}] +- {margin:.3g}"
        )

    def _array(self, values: tuple[Any, ...], age_s: Any) -> Estimate:
        arrays = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in values))
        shape = arrays[0].shape
        x_all = np.stack([a.ravel() for a in arrays], axis=1)
        # Every read input finite; the network takes its own (the first) columns.
        finite = np.isfinite(x_all).all(axis=1)
        x = x_all[:, : len(self.inputs)]
        xs = 2.0 * (x - np.asarray(self._lo)) / np.asarray(self._span) - 1.0
        xs[~finite] = 0.0
        excess_j = np.abs(xs) - 1.0
        excess = np.clip(excess_j.max(axis=1, initial=0.0), 0.0, None)
        out, var = self._k.rows(xs)
        mean = np.where(finite, (out + 1.0) * self._k.half + self._k.y_min, np.nan)
        std = np.sqrt(var) * self._k.half * (1.0 + self.std_widen_per_unit * excess)
        std[~finite] = np.inf
        reasons: dict[int, list[str]] = {}
        for i in np.flatnonzero(~finite):
            bad = [self.reads[j] for j in np.flatnonzero(~np.isfinite(x_all[i]))]
            reasons.setdefault(int(i), []).append(f"non-finite input {', '.join(bad)}")
        margin = np.asarray(self._range_margin)
        unchecked = (x < np.asarray(self._checked_lo) - margin) | (
            x > np.asarray(self._checked_hi) + margin
        )
        for i in np.flatnonzero(finite & unchecked.any(axis=1)):
            for j in np.flatnonzero(unchecked[i]):
                reasons.setdefault(int(i), []).append(self._range_reason(int(j), float(x[i, j])))
        if age_s is not None:
            age = np.broadcast_to(np.asarray(age_s, dtype=np.float64), shape).ravel()
            for i in np.flatnonzero(~(age <= self.stale_after_s)):
                reasons.setdefault(int(i), []).append(self._stale_reason(float(age[i])))
        if reasons:
            text = {i: "; ".join(r) for i, r in reasons.items()}
            reason = np.full(x.shape[0], "", dtype=f"<U{max(map(len, text.values()))}")
            reason[list(text)] = list(text.values())
        else:
            reason = np.full(x.shape[0], "")
        valid = reason == ""
        if shape == ():
            return Estimate(float(mean[0]), float(std[0]), bool(valid[0]), str(reason[0]))
        return Estimate(
            mean.reshape(shape), std.reshape(shape), valid.reshape(shape), reason.reshape(shape)
        )

    # ---------------------------------------------------------------------- streaming
    def step(self, now_s: float | None = None, **extra: Any) -> Estimate:
        """Estimate from the front end's latest raw samples (``est.front_end``); never raises.

        ``now_s`` is the loop's clock (same clock as the samples' ``t_s``); the inputs' age is
        ``now_s`` minus the older of the latest motor and photodiode samples. The front end
        makes ``flexor_mm``, ``extensor_mm``, ``intensity_ratio``, ``photodiode_v`` and
        ``direction``; a model's other inputs are passed in ``extra`` by name.
        """
        try:
            feats = self.front_end.features(now_s)
            age = feats.pop("age_s")
            feats.update(extra)
        except Exception as exc:  # a front end that is not zeroed, or no samples yet
            e = Estimate(math.nan, math.inf, False, str(exc))
            return _new_estimate(UncalibratedEstimate, e) if self.uncalibrated else e
        return self.estimate(age_s=age, **feats)

    def __repr__(self) -> str:
        return (
            f"LiveEstimator({self.target} {self.version}, inputs={list(self.inputs)}, "
            f"unit={self.unit!r}, path={str(self.artifact.path)!r})"
        )


def _prior_from_meta(artifact: Artifact) -> KinematicPrior | None:
    """The artifact's prior (``model.json`` ``prior``), or None."""
    meta = artifact.meta.get("prior")
    if not meta:
        return None
    finger = from_dict(FingerConfig, meta["finger"], "prior.finger")
    prior = make_prior(str(meta["kind"]), artifact.target, finger)
    if prior is None:
        raise ArtifactError(
            f"{artifact.path}: prior {meta['kind']!r} does not apply to {artifact.target}"
        )
    return prior


def _through_fit(e: Estimate, fit: SessionFit, direction: Any) -> Estimate:
    """An estimate through the session fit (:meth:`SessionFit.apply`); never raises."""
    try:
        value, std = fit.apply(e.value, e.std, direction)
    except Exception as exc:  # the loop must go on
        return Estimate(math.nan, math.inf, False, f"estimator error: {exc}")
    return Estimate(value, std, e.valid, e.reason)


def _calibrated(base: Any, fit: SessionFit) -> Any:
    """``chain(values, age_s)`` through the session fit: its value and std."""

    def estimate(values: dict[str, Any], age_s: Any) -> Estimate:
        return _through_fit(base(values, age_s), fit, values.get("direction", 0.0))

    return estimate


def _calibrated_adjust(adjust: Any, fit: SessionFit) -> Any:
    """``adjust(e, features)`` (:func:`_adjusted`) through the session fit, for the bank."""

    def adjust_calibrated(e: Estimate, feats: dict[str, Any]) -> Estimate:
        return _through_fit(adjust(e, feats), fit, feats.get("direction", 0.0))

    return adjust_calibrated


#: Types that are never a reading, whatever they convert to (numpy would read ``'5'`` as 5).
_NOT_NUMBERS = (str, bytes, bytearray, bool, np.bool_, complex, np.complexfloating)


def _door(value: Any) -> tuple[Any, str | None]:
    """Whether ``value`` is a reading: ``(None, None)`` as it is, ``((filled, mask), None)``
    for a masked array (its masked elements NaN), ``(None, kind)`` for what is no number
    (a str, bytes, bool, complex or None, or an array of them or of objects)."""
    t = type(value)
    if t is float or t is int or t is np.float64:
        return None, None
    if isinstance(value, _NOT_NUMBERS) or value is None:
        return None, "complex" if isinstance(value, (complex, np.complexfloating)) else t.__name__
    if isinstance(value, np.ma.MaskedArray):  # np.asarray would drop the mask
        data = np.ma.getdata(value)
        if data.dtype.kind not in "iuf":
            return None, _DTYPE_KINDS.get(data.dtype.kind, str(data.dtype))
        mask = np.ma.getmaskarray(value)
        return (np.where(mask, np.nan, data.astype(np.float64)), mask), None
    try:
        kind = np.asarray(value).dtype.kind  # without a dtype: '5' stays a string
    except Exception:  # ragged and the like: the network's path reports them
        return None, None
    if kind in "iuf":
        return None, None
    return None, _DTYPE_KINDS.get(kind, "non-numeric")


_DTYPE_KINDS = {"b": "bool", "c": "complex", "U": "str", "S": "bytes", "O": "object",
                "M": "datetime", "m": "timedelta", "V": "void"}  # fmt: skip


def _kind_reason(name: str, kind: str) -> str:
    if kind == "complex":  # numpy would drop the imaginary part with a warning
        return f"complex input {name!r}"
    return f"non-numeric input {name!r} ({kind})"


def _by_name(args: tuple[Any, ...], given: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """The thesis's positional inputs joined to the named ones, or the mix-up's reason."""
    if len(args) > len(THESIS_INPUTS):
        return given, (
            f"{len(args)} inputs by position: at most {len(THESIS_INPUTS)} "
            f"({', '.join(THESIS_INPUTS)}); give inputs by name"
        )
    twice = [n for n in THESIS_INPUTS[: len(args)] if n in given]
    if twice:
        return given, f"input {', '.join(repr(n) for n in twice)} given by position and by name"
    return {**dict(zip(THESIS_INPUTS, args, strict=False)), **given}, ""


def _masked(e: Estimate, masks: dict[str, Any]) -> Estimate:
    """``e`` with the masked elements of the inputs invalid: no value, the reason naming them."""
    shape = np.shape(e.value)
    hit = {n: np.broadcast_to(m, shape) for n, m in masks.items() if np.any(m)}
    if not hit:
        return e
    if shape == ():
        names = ", ".join(hit)
        return Estimate(math.nan, math.inf, False, f"masked input {names}")
    value = np.array(e.value, np.float64, copy=True)
    std = np.array(e.std, np.float64, copy=True)
    valid = np.array(e.valid, bool, copy=True)
    reason = np.array(e.reason, object, copy=True)
    anywhere = np.zeros(shape, bool)
    for m in hit.values():
        anywhere |= m
    for idx in zip(*np.nonzero(anywhere), strict=True):
        reason[idx] = "masked input " + ", ".join(n for n, m in hit.items() if m[idx])
    value[anywhere], std[anywhere], valid[anywhere] = np.nan, np.inf, False
    return Estimate(value, std, valid, reason.astype(str))


def _adjusted(
    net: Any, prior: KinematicPrior | None, shift_std: float, weight: float
) -> tuple[Any, Any]:
    """``chain(values, age_s)`` that returns ``prior(...) + weight * network`` with the std
    ``sqrt((weight * std)^2 + shift_std^2)`` (``model.json`` ``correction_weight`` and
    ``session_shift_std``, :mod:`pipeline.train.session_shift`), and ``adjust(e, features)``, the
    same step on a network estimate already made (scalars; :mod:`rig.estimator`)."""
    shift_var = shift_std * shift_std
    pick_prior = None if prior is None else picker(prior.inputs)

    def adjust_scalar(e: Estimate, feats: dict[str, Any]) -> Estimate:
        # Floats through math and the prior's scalar form: numpy on one float costs more
        # than the network.
        # As floats: a numpy float32 input would otherwise interpolate in float32, off the
        # array path (which converts to float64) by 1e-7.
        base = 0.0 if pick_prior is None else prior.scalar(*map(float, pick_prior(feats)))  # type: ignore[union-attr]
        net_std = e.std
        if weight != 1.0 and net_std != math.inf:  # an invalid input's inf std stays inf
            net_std = weight * net_std
        std = math.sqrt(net_std * net_std + shift_var)
        return _new_estimate(Estimate, (base + weight * e.value, std, e.valid, e.reason))

    def estimate(values: dict[str, Any], age_s: Any) -> Estimate:
        e = None
        try:
            e = net(values, age_s)
            if isinstance(e.value, float):
                return adjust_scalar(e, values)
            base = 0.0 if pick_prior is None else prior(*pick_prior(values))  # type: ignore[misc]
            with np.errstate(all="ignore"):  # inf * 0 and the like: the output's checks
                # An infinite std (an invalid input) stays infinite whatever the weight.
                net_std = (
                    e.std if weight == 1.0 else np.where(np.isinf(e.std), np.inf, weight * e.std)
                )
                std = np.sqrt(np.square(net_std) + shift_var)
                # Inputs of mismatched shapes, or ones the network refused, can leave ``base``
                # and the network's answer of different shapes: converting them is the risk.
                value = np.asarray(base + weight * e.value, dtype=np.float64)
            std = np.broadcast_to(std, value.shape).astype(np.float64)
            return Estimate(value, std, e.valid, e.reason)
        except Exception as exc:  # the loop must go on; keep the network's own reason if any
            reason = getattr(e, "reason", None)
            if not (isinstance(reason, str) and reason):
                reason = f"estimator error: {exc}"
            return Estimate(math.nan, math.inf, False, reason)

    return estimate, adjust_scalar


def _checked_range(
    artifact: Artifact, lo: list[float], hi: list[float]
) -> list[tuple[float, float]]:
    """Per network input, where it was checked against labels: the training range, and for a
    calibrated version the inputs its routine's labelled rows covered
    (``session_calibration.input_range``), together."""
    out = list(zip(lo, hi, strict=True))
    seen = (artifact.meta.get("session_calibration") or {}).get("input_range")
    if seen is None:
        return out
    key = f"{artifact.path}: session_calibration.input_range"
    if not isinstance(seen, dict):
        raise ArtifactError(f"{key}: expected a mapping of input to [lo, hi], got {seen!r}")
    pos = {n: i for i, n in enumerate(artifact.inputs)}
    for name, pair in seen.items():
        if name not in pos:
            raise ArtifactError(f"{key}.{name}: not an input of this model ({artifact.inputs})")
        try:
            s_lo, s_hi = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise ArtifactError(f"{key}.{name}: expected [lo, hi], got {pair!r}") from None
        if not (math.isfinite(s_lo) and math.isfinite(s_hi) and s_lo <= s_hi):
            raise ArtifactError(f"{key}.{name}: [{s_lo}, {s_hi}] is not a range")
        j = pos[name]
        out[j] = (min(out[j][0], s_lo), max(out[j][1], s_hi))
    return out


def _output_range(artifact: Artifact, has_prior: bool) -> tuple[float, float] | None:
    """The training labels' range: ``output.train_min``/``train_max`` where recorded; for a
    network without a prior its output scaling (the labels' mapminmax range); else None."""
    out = artifact.meta.get("output") or {}
    lo, hi = out.get("train_min"), out.get("train_max")
    if lo is None or hi is None:
        if has_prior:
            return None
        lo, hi = artifact.params["y_min"][0], artifact.params["y_max"][0]
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ArtifactError(f"{artifact.path}: output range [{lo}, {hi}] is not a range")
    # A calibrated version also knows its session's own labels over the routine's full close:
    # a mounting that bends a joint further than the training sessions did is not beyond them.
    seen = (artifact.meta.get("session_calibration") or {}).get("label_range")
    if seen is not None:
        s_lo, s_hi = float(seen[0]), float(seen[1])
        if not (math.isfinite(s_lo) and math.isfinite(s_hi) and s_lo <= s_hi):
            raise ArtifactError(f"{artifact.path}: session_calibration.label_range {seen}")
        lo, hi = min(lo, s_lo), max(hi, s_hi)
    return lo, hi


def _marking(estimate: Any) -> Any:
    """``estimate`` whose every result is an :class:`UncalibratedEstimate`."""

    def marked(*args: Any, **kwargs: Any) -> Estimate:
        return _new_estimate(UncalibratedEstimate, estimate(*args, **kwargs))

    return marked
