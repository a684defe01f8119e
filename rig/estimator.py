"""The live estimator the controllers import: a verified artifact in, estimates with validity out.

``LiveEstimator.load("models/theta_total_deg/latest")`` verifies the artifact
(:func:`rig.artifact.load_artifact`); ``est.estimate(**features)`` (the inputs by name: every
name in ``est.reads``) returns an :class:`Estimate` with ``value``, ``std``, ``valid`` and
``reason``, as floats for scalar inputs and as arrays (``valid`` bool, ``reason`` str, ``''``
where valid) for arrays. Names the model does not read are ignored; the thesis's three inputs
may also come by position (``flexor_mm, extensor_mm, intensity_ratio``).
:class:`rig.front_end.StreamingFrontEnd` (``est.front_end``) makes every input from raw motor
ticks, loads and photodiode counts with the align stage's own functions.
``LiveEstimator.load_all("models", session=...)`` loads a session's calibrated bank
(:meth:`EstimatorBank.load`).

Validity rules (never an exception in the loop; the limits are recorded in the artifact's
``validity`` and can be overridden at load). Without a value the estimate is ``value`` NaN,
``std`` inf, on every path:

* **Missing, mixed up or no number**: a read input missing (``"missing input '<name>'"``),
  more than three by position or one given both ways, a ``str``, ``bytes``, ``bool``, ``None``,
  complex or object input (``"non-numeric input '<name>' (<type>)"``, never converted), a
  masked element (``"masked input <name>"``, that element only).
* **NaN or infinite input**: reason ``"non-finite input <name>"``.
* **Outside the training range.** Each input is scaled like the network sees it,
  ``xs = 2 (x - min) / (max - min) - 1`` (``[-1, 1]`` over the training data). Its excess
  ``e = max(0, |xs| - 1)`` is the distance beyond the range in half-spans. Whenever the
  largest excess is positive the std is widened to ``std * (1 + std_widen_per_unit * e)``
  (default 10: doubled at 10 % of a half-span outside) on top of the MacKay std, which
  alone grows too slowly outside the data. Beyond the margin, ``e > 2 *
  range_margin_fraction`` (default 5 % of the span on either side), the estimate is flagged
  invalid (reason ``"out of training range: <name>=<x> not in [lo, hi] +- margin"``) but
  ``value`` and the widened ``std`` are still given.
* **Stale input**: ``age_s`` (seconds since the inputs were sampled) above ``stale_after_s``
  (or NaN) flags invalid, reason ``"stale input: ..."``; value and std are still given.
* **Beyond the training labels**: an estimate outside ``output_range`` (``model.json``
  ``output.train_min``/``train_max``, and for a calibrated version the range of its session's
  routine labels, ``session_calibration.label_range``, with it) by more than
  ``output_margin`` is invalid, reason ``"out of training label range: ..."``; value and std
  are still given.

* **Another session**: an artifact trained on sessions with the calibration routine records
  the session curve's prior (``session_calibration_prior``); its prior predictive std at the
  estimate (:meth:`rig.session_calibration.SessionPrior.predictive`) is added in quadrature.
  Older artifacts record only ``session_shift_std``, the error the held-out sessions showed
  beyond the network's own std (:mod:`pipeline.train.session_shift`), added to every std.
* **Prior**: an artifact with a ``prior`` (the nominal tendon kinematics, on the travels or
  with each tendon's stretch taken out) adds it to the network's value, weighted by
  ``correction_weight`` (:class:`rig.features.KinematicPrior`, :mod:`pipeline.train.session_shift`).

Several failures join their reasons with ``"; "``. The network is evaluated by
:class:`rig.mlp.PreparedMLP` (six small numpy calls per scalar estimate, the array
path batched), which agrees with :func:`rig.mlp.mlp_predict_numpy` to rounding.

Every instance's ``estimate`` is the scalar fast path (:mod:`rig.scalar_path`) in front of the
general one: numbers inside the training range, not stale, get the same estimate to rounding
with float arithmetic around the network's products (and no network pass where the prior's
weight is 0); anything else takes the general path above.
"""

from __future__ import annotations

import math
import operator
import os
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rig import mlp
from rig.artifact import (
    MANIFEST,
    Artifact,
    ArtifactError,
    calibrated_sessions,
    list_calibrated,
    list_versions,
    load_artifact,
    sha256_file,
)
from rig.config import FingerConfig, from_dict
from rig.features import KinematicPrior, make_prior
from rig.front_end import StreamingFrontEnd
from rig.mlp import BlockMLP, PreparedMLP, StackedMLP, native_evaluate
from rig.scalar_path import (
    SCALAR_TYPES,
    ScalarFit,
    ScalarPrior,
    fast_admission,
    fit_spec,
    make_scalar_estimate,
    native_finish,
    picker,
    prior_spec,
)
from rig.session_calibration import SessionFit, SessionPrior

__all__ = [
    "SCALAR_TYPES",
    "Estimate",
    "EstimatorBank",
    "LiveEstimator",
    "StreamingFrontEnd",
    "UncalibratedEstimate",
]

THESIS_INPUTS = ("flexor_mm", "extensor_mm", "intensity_ratio")

#: Defaults when an artifact records no validity rules (see the module docstring).
DEFAULT_VALIDITY = {"range_margin_fraction": 0.05, "std_widen_per_unit": 10.0, "stale_after_s": 0.1}


_SCALAR_TYPES = SCALAR_TYPES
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
        A verified artifact (:func:`rig.artifact.load_artifact`).
    range_margin_fraction, std_widen_per_unit, stale_after_s
        Override the artifact's validity rules (module docstring).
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
        self._margin_s = 2.0 * self.range_margin_fraction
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
        them, the output's checks) with the scalar fast path in front (:mod:`rig.scalar_path`),
        and the pieces the bank's fast path reads per target (``_final`` at every call, so
        adapting an estimator in a bank counts)."""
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
        #: (:func:`rig.scalar_path.make_scalar_estimate`).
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
        """Calibrate this estimator to its session in memory (:mod:`rig.session_calibration`):
        the session's curve on top of the deployed estimate, its residual in place of the
        unseen-session shift."""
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
        rig.artifact.ArtifactError
            If the artifact fails verification (this is a start-up check, not the loop).
        """
        return cls(load_artifact(path, expect_inputs, expect_target), **rules)

    @classmethod
    def load_all(
        cls,
        root: str | os.PathLike[str] = "models",
        targets: list[str] | tuple[str, ...] | None = None,
        *,
        session: str | None = None,
        labels: str = "camera",
        allow_uncalibrated: bool = False,
        **rules: float,
    ) -> EstimatorBank:
        """The newest version of every target under ``root`` as one :class:`EstimatorBank`
        (``bank.estimate(**features)``, ``bank.step(now_s)``: every target in one call); with
        ``session``, that session's newest calibrated versions (:meth:`EstimatorBank.load`)."""
        return EstimatorBank.load(
            root,
            targets,
            session=session,
            labels=labels,
            allow_uncalibrated=allow_uncalibrated,
            **rules,
        )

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
        the validity rules of the module docstring (no prior, no session shift)."""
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
                if e > self._margin_s:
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

    def _range_reason(self, j: int, v: float) -> str:
        lo, span = self._lo[j], self._span[j]
        margin = self.range_margin_fraction * span
        return (
            f"out of training range: {self.inputs[j]}={v:.4g} not in "
            f"[{lo:.4g}, {lo + span:.4g}] +- {margin:.3g}"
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
        for i in np.flatnonzero(finite & (excess > self._margin_s)):
            for j in np.flatnonzero(excess_j[i] > self._margin_s):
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


def session_folders(
    root: str | os.PathLike[str],
    targets: list[str] | tuple[str, ...],
    session: str,
    labels: str = "camera",
    allow_uncalibrated: bool = False,
) -> dict[str, tuple[Path, bool]]:
    """Per target, the version folder a bank of ``session`` runs and whether it is calibrated
    to it: its newest version calibrated with ``labels``, or (``allow_uncalibrated``) its
    newest base version.

    Raises
    ------
    ArtifactError
        One line naming the session when it has no calibrated version of any target, or the
        target and the session when one has none (without ``allow_uncalibrated``).
    """
    root = Path(root)
    found = {t: list_calibrated(root / t, session, labels) for t in targets}
    if not any(found.values()):
        other = sorted({n for t in targets for n in calibrated_sessions(root / t)})
        have = f"; calibrated here: {', '.join(other)}" if other else ""
        raise ArtifactError(
            f"session {session!r}: no version calibrated to it with labels {labels!r} under "
            f'{root} (run `make calibrate ARGS="session={session} labels={labels}"`){have}'
        )
    out = {}
    for t in targets:
        if found[t]:
            out[t] = (found[t][-1][1], True)
            continue
        if not allow_uncalibrated:
            raise ArtifactError(
                f"{root / t}: no version calibrated to session {session!r} with labels "
                f"{labels!r} (calibrate it, or load with allow_uncalibrated=True to run it on "
                "its base version)"
            )
        versions = list_versions(root / t)
        if not versions:
            raise ArtifactError(f"{root / t}: no model versions (run `make export`)")
        out[t] = (versions[-1][1], False)
    return out


def load_for_session(
    path: Path, target: str, session: str, labels: str, calibrated: bool, **rules: float
) -> LiveEstimator:
    """One folder of :func:`session_folders`, verified: a calibrated one must say so in its
    ``model.json``; a base one runs marked uncalibrated (:class:`UncalibratedEstimate`)."""
    est = LiveEstimator(load_artifact(path, expect_target=target), **rules)
    if calibrated:
        cal = est.artifact.meta.get("session_calibration") or {}
        if cal.get("session") != session or cal.get("labels") != labels:
            raise ArtifactError(
                f"{path / 'model.json'}: its session_calibration names session "
                f"{cal.get('session')!r} with labels {cal.get('labels')!r}, not its folder's "
                f"{session!r} with {labels!r}"
            )
    else:
        est.uncalibrated_session = session
        est._install()
    return est


def session_estimators(
    estimators: dict[str, LiveEstimator], session: str, labels: str, allow_uncalibrated: bool
) -> dict[str, LiveEstimator]:
    """``estimators`` with each replaced by its target's newest version calibrated to
    ``session`` with ``labels`` (:func:`session_folders`; same names, each its own validity
    rules), from the models folder they were loaded from. One that already is that folder's
    model is kept as it is, not loaded and verified again.

    Raises
    ------
    rig.artifact.ArtifactError
        As :meth:`EstimatorBank.load`; or if they come from several folders.
    """
    roots = {Path(e.artifact.path).resolve().parents[1] for e in estimators.values()}
    if len(roots) > 1:
        raise ArtifactError(
            f"session {session!r}: the estimators come from several models folders "
            f"({', '.join(sorted(map(str, roots)))}); load them from one"
        )
    if not roots:
        return {}
    root = roots.pop()
    targets = list(dict.fromkeys(e.target for e in estimators.values()))
    folders = session_folders(root, targets, session, labels, allow_uncalibrated)
    out = {}
    for name, est in estimators.items():
        path, calibrated = folders[est.target]
        here = Path(est.artifact.path).resolve() == Path(path).resolve()
        if here and (est.calibrated if calibrated else est.uncalibrated_session == session):
            out[name] = est
            continue
        rules = {k: getattr(est, k) for k in DEFAULT_VALIDITY}
        out[name] = load_for_session(path, est.target, session, labels, calibrated, **rules)
    return out


# --------------------------------------------------------------------------------------------
# Every exported target in one call: live estimators sharing one front end and one network pass.
#
# ``bank = LiveEstimator.load_all("models")`` (or ``EstimatorBank.load``) loads the newest
# version of every target under ``models/`` (each verified, :func:`rig.artifact.load_artifact`)
# and returns an :class:`EstimatorBank`:
#
# * ``bank.estimate(age_s=..., **features)`` takes the union of the artifacts' inputs by name
#   (``bank.inputs``) and returns ``{target: Estimate}``, each with ``value``, ``std``, ``valid``
#   and ``reason`` exactly as that target's :class:`~rig.estimator.LiveEstimator` gives them;
# * ``bank.step(now_s, **extra)`` makes the features once from the raw readings through the
#   shared :class:`~rig.front_end.StreamingFrontEnd` (``bank.front_end``; every artifact must
#   record the same front-end parameters) and estimates every target from them.
#
# Why a bank: a controller that wants all five targets otherwise makes five calls, each
# repeating the front end and dispatching six small numpy calls for its network. A bank's
# ``estimate`` takes three paths:
#
# * numbers inside every target's training range, not stale (the loop's common case):
#   :func:`_bank_fast_path`: one pick and check of the union's inputs, one call of the compiled
#   pass over the networks that reach an estimate (:func:`rig.mlp.native_evaluate`; without the
#   extension :class:`rig.mlp.BlockMLP` for up to two, else :class:`rig.mlp.StackedMLP`; a prior
#   at weight 0 needs none), one prior total and joint
#   spread for every angle target, then each target's weight, shift and session fit
#   (``LiveEstimator._final``, read at every call: ``bank[target].adapt(fit)`` counts);
# * other finite scalars (outside a range, stale): every network in one stacked pass, then each
#   target's own rules (``LiveEstimator._net_estimate`` and its ``_adjust_scalar``);
# * anything else (arrays, NaN, a missing input, a linear network): each target's ``estimate``.
#
# All three give each target what its own :class:`LiveEstimator` gives. Never raises in the
# loop. Numpy only, and the optional compiled pass (rig/_native.c: CPython and libm).


class EstimatorBank:
    """Live estimators of several targets behind one front end (module docstring).

    Parameters
    ----------
    estimators
        One :class:`~rig.estimator.LiveEstimator` per target (targets must differ).

    Raises
    ------
    ArtifactError
        If two estimators share a target, or their artifacts record different front ends.
    """

    def __init__(self, estimators: list[LiveEstimator]) -> None:
        if not estimators:
            raise ArtifactError("estimator bank: no estimators")
        targets = [e.target for e in estimators]
        dup = sorted({t for t in targets if targets.count(t) > 1})
        if dup:
            raise ArtifactError(f"estimator bank: target(s) {dup} given more than once")
        first = estimators[0]
        fe0 = first.artifact.meta.get("front_end", {})
        for e in estimators[1:]:
            if e.artifact.meta.get("front_end", {}) != fe0:
                raise ArtifactError(
                    f"estimator bank: {e.artifact.path} records a front end other than "
                    f"{first.artifact.path} (model.json 'front_end'); one front end serves "
                    "every target, so export them from one run"
                )
        self.estimators = {e.target: e for e in estimators}
        self.targets = tuple(targets)
        #: The union of the targets' inputs, in first-seen order.
        self.inputs = tuple(dict.fromkeys(n for e in estimators for n in e.inputs))
        #: What the targets read beyond their networks' inputs (a prior's, a fit's direction).
        self._others = tuple(
            dict.fromkeys(n for e in estimators for n in e.reads if n not in self.inputs)
        )
        self.front_end = StreamingFrontEnd.from_artifact(first.artifact)
        for e in estimators:
            e.front_end = self.front_end  # bank[target].step reads the shared samples too
        # Networks with hidden units go through one stacked pass; linear ones on their own.
        self._stacked_est = [e for e in estimators if e._k.h > 0]
        self._stack: StackedMLP | None = None
        if self._stacked_est:
            col = {n: i for i, n in enumerate(self.inputs)}
            self._stack = StackedMLP(
                [e._k for e in self._stacked_est],
                [[col[n] for n in e.inputs] for e in self._stacked_est],
                len(self.inputs),
            )
        # Per stacked target: its inputs picked from the union's values (a tuple, in its order).
        pos = {n: i for i, n in enumerate(self.inputs)}
        self._plan = [(e.target, e, picker([pos[n] for n in e.inputs])) for e in self._stacked_est]
        self._linear = [e for e in estimators if e._k.h == 0]
        fast = _bank_fast_path(self, EstimatorBank.estimate.__get__(self))
        if fast is not None:
            self.estimate = fast  # type: ignore[method-assign]
        if any(e.uncalibrated for e in estimators):
            self.estimate = self._marking(self.estimate)  # type: ignore[method-assign]

    def _marking(self, estimate: Any) -> Any:
        """``estimate`` with the targets run uncalibrated marked (read at every call:
        adapting one in memory calibrates it)."""
        ests = self.estimators

        def marked(*args: Any, age_s: Any = None, **features: Any) -> dict[str, Estimate]:
            result = estimate(*args, age_s=age_s, **features)
            for t, e in ests.items():
                if e.uncalibrated:
                    result[t] = _new_estimate(UncalibratedEstimate, result[t])
            return result

        return marked

    @property
    def uncalibrated(self) -> tuple[str, ...]:
        """The targets run on their base version for want of a calibrated one (their
        estimates are :class:`UncalibratedEstimate`)."""
        return tuple(t for t, e in self.estimators.items() if e.uncalibrated)

    def versions(self) -> dict[str, dict[str, Any]]:
        """What each target runs: ``{target: {"path", "version", "manifest_sha256", "session",
        "labels"}}``, the version folder, its name, the SHA-256 of its ``manifest.json`` as
        loaded, and the session and labels it is calibrated to (None for a base version)."""
        return {t: e.version_record() for t, e in self.estimators.items()}

    @classmethod
    def load(
        cls,
        root: str | os.PathLike[str] = "models",
        targets: list[str] | tuple[str, ...] | None = None,
        *,
        session: str | None = None,
        labels: str = "camera",
        allow_uncalibrated: bool = False,
        **rules: float,
    ) -> EstimatorBank:
        """The newest version of every target under ``root`` (or of ``targets``), verified.

        With ``session``, each target's newest version calibrated to that session with
        ``labels`` (``<target>/v<N>-<session>-<labels>/``, the highest base ``N``). A target
        without one is refused, unless ``allow_uncalibrated``: it then loads its newest base
        version and every estimate of it is an :class:`UncalibratedEstimate`
        (``r.uncalibrated`` true). ``rules`` override every artifact's validity rules (see
        :class:`LiveEstimator`).

        Raises
        ------
        ArtifactError
            If ``root`` has no target with a version, a named target has none, ``session`` has
            no calibrated version (of one target, or of any), or an artifact fails
            verification.
        """
        root = Path(root)
        if targets is None:
            found = (
                sorted(p.name for p in root.iterdir() if list_versions(p)) if root.is_dir() else []
            )
            if not found:
                raise ArtifactError(f"{root}: no model targets with a version (run `make export`)")
            targets = found
        if session is None:
            estimators = []
            for t in targets:
                versions = list_versions(root / t)
                if not versions:
                    raise ArtifactError(f"{root / t}: no model versions (run `make export`)")
                estimators.append(LiveEstimator(load_artifact(versions[-1][1]), **rules))
            return cls(estimators)
        folders = session_folders(root, targets, session, labels, allow_uncalibrated)
        return cls(
            [load_for_session(p, t, session, labels, c, **rules) for t, (p, c) in folders.items()]
        )

    def __getitem__(self, target: str) -> LiveEstimator:
        return self.estimators[target]

    def __iter__(self) -> Iterator[str]:
        return iter(self.targets)

    def __len__(self) -> int:
        return len(self.targets)

    # ---------------------------------------------------------------------- estimate
    def estimate(self, *args: Any, age_s: Any = None, **features: Any) -> dict[str, Estimate]:
        """Every target from the union of inputs by name; never raises.

        Parameters
        ----------
        age_s
            Seconds since the inputs were sampled; ``None``: not checked.
        **features
            The inputs by name (``bank.inputs``); names no target takes are ignored, a missing
            one makes the targets that read it invalid. Inputs by position are invalid.

        Returns
        -------
        dict
            ``{target: Estimate}`` in ``bank.targets`` order; floats for scalar inputs,
            arrays of the inputs' broadcast shape otherwise.
        """
        if args:
            reason = f"{len(args)} inputs by position: a bank takes its inputs by name"
            return {t: Estimate(math.nan, math.inf, False, reason) for t in self.targets}
        try:
            stack = self._stack
            if stack is not None and (age_s is None or type(age_s) in SCALAR_TYPES):
                # Every input a target reads a finite number: one stacked pass, then each
                # target's own rules (the general path's, on floats).
                others = [features[n] for n in self._others]  # missing: the general path
                if not (SCALAR_TYPES.issuperset(map(type, others)) and math.isfinite(sum(others))):
                    raise TypeError(others)
                z, z_neg = stack.z, stack.z_neg
                values = [features[n] for n in self.inputs]
                total = 0.0
                for j, v in enumerate(values):
                    if type(v) not in SCALAR_TYPES:
                        raise TypeError(v)  # arrays and the like: the general path
                    z[j] = v
                    z_neg[j] = -v
                    total += v
                if math.isfinite(total):  # NaN/inf would reach every network: general path
                    outs, variances = stack.evaluate()
                    result: dict[str, Estimate] = {}
                    for (target, est, pick), out, var in zip(
                        self._plan, outs, variances, strict=True
                    ):
                        e = est._net_estimate(pick(values), out, var, age_s)
                        # Read at every call: adapting an estimator (its session calibration)
                        # after the bank was made changes this step.
                        adjust = est._adjust_scalar
                        result[target] = est._settle(e if adjust is None else adjust(e, features))
                    if not self._linear:
                        return result
                    for est in self._linear:
                        result[est.target] = self._one(est, features, age_s)
                    return {t: result[t] for t in self.targets}
        except Exception:  # anything unusual: every target through its own estimate
            pass
        return {t: self._one(e, features, age_s) for t, e in self.estimators.items()}

    @staticmethod
    def _one(est: LiveEstimator, features: dict[str, Any], age_s: Any) -> Estimate:
        """One target through its estimator's own ``estimate`` (which never raises)."""
        return est.estimate(age_s=age_s, **features)

    # ---------------------------------------------------------------------- streaming
    def step(self, now_s: float | None = None, **extra: Any) -> dict[str, Estimate]:
        """Every target from the front end's latest raw samples (``bank.front_end``).

        ``now_s`` is the loop's clock (the samples' clock); the inputs' age is ``now_s``
        minus the older of the latest motor and photodiode samples. Inputs the front end does
        not make are passed in ``extra`` by name. Never raises: before a rezero or a sample,
        every target is invalid with the front end's reason.
        """
        try:
            feats = self.front_end.features(now_s)
        except Exception as exc:
            cls = {t: UncalibratedEstimate if e.uncalibrated else Estimate
                   for t, e in self.estimators.items()}  # fmt: skip
            return {t: cls[t](math.nan, math.inf, False, str(exc)) for t in self.targets}
        age = feats.pop("age_s")
        feats.update(extra)
        return self.estimate(age_s=age, **feats)

    def __repr__(self) -> str:
        items = ", ".join(f"{t} {e.version}" for t, e in self.estimators.items())
        return f"EstimatorBank({items}; inputs={list(self.inputs)})"


def _bank_fast_path(bank: EstimatorBank, general: Any) -> Any:
    """``bank.estimate`` for numbers inside every target's training range, ``general`` for
    everything else; None where it does not apply (a target without the scalar fast path, a
    linear network). One pick of the union's inputs, one stacked pass over the networks that
    reach an estimate (a prior with weight 0 needs none), one prior total (and joint spread)
    per geometry, then each target's own last step (``est._final``, read at every call: the
    fast path's arithmetic, :func:`rig.scalar_path.make_scalar_estimate`)."""
    ests = [bank.estimators[t] for t in bank.targets]
    if any(e._final is None or (e._use_network and e._k.h == 0) for e in ests):
        return None
    union = bank.inputs
    pos = {n: i for i, n in enumerate(union)}
    # Inside every target's range: the tightest bounds of the targets reading each input.
    lo_u, hi_u = [-math.inf] * len(union), [math.inf] * len(union)
    for e in ests:
        for n, lo, hi in zip(e.inputs, e._lo, e._hi, strict=True):
            lo_u[pos[n]], hi_u[pos[n]] = max(lo_u[pos[n]], lo), min(hi_u[pos[n]], hi)
    lo_u, hi_u = tuple(lo_u), tuple(hi_u)  # lo + v, v + hi: both bounds in one C loop
    stale_after_s = min(e.stale_after_s for e in ests)
    nets = [e for e in ests if e._use_network]
    columns = [[pos[n] for n in e.inputs] for e in nets]
    # Every network's (output, variance) as one flat tuple, in one call of the compiled pass;
    # without the extension, one numpy pass: block-diagonal for the few networks the shipped
    # bank evaluates (two; its dense work grows with the square of the count), batched beyond.
    evaluate_nets: Callable[[tuple[Any, ...]], Any] | None = None
    if nets:
        evaluate_nets = native_evaluate([e._k for e in nets], columns, len(union))
    if nets and evaluate_nets is None:
        layout = BlockMLP if len(nets) <= 2 else StackedMLP
        stack = layout([e._k for e in nets], columns, len(union))
        zz, evaluate_stack = stack.zz, stack.evaluate
        # The raw inputs and their negatives in one C call (rows of ``zz``: [x, 1], [-x, -1]).
        write, neg = struct.Struct(f"{2 * len(union) + 1}d").pack_into, operator.neg

        def evaluate_nets(v: tuple[Any, ...]) -> list[float]:
            write(zz, 0, *v, 1.0, *map(neg, v))
            outs, variances = evaluate_stack()
            return [x for pair in zip(outs, variances, strict=True) for x in pair]

    groups: dict[Any, int] = {}
    priors: list[ScalarPrior] = []
    needs_joints: list[bool] = []
    plan = []
    for e in ests:
        gi = -1
        joint = None
        if e.prior is not None:
            p = ScalarPrior(e.prior, [pos[n] for n in e.prior.inputs])
            gi = groups.setdefault(p.key, len(priors))
            if gi == len(priors):
                priors.append(p)
                needs_joints.append(False)
            joint = p.joint
            if joint is not None:
                needs_joints[gi] = True
        ni = 2 * nets.index(e) if e._use_network else -1  # its output's place in nets_out
        plan.append((e.target, e, ni, gi, joint, e._k.half, e._k.y_min, e._out_lo, e._out_hi))
    if mlp.NATIVE is not None:
        return _compiled_bank_path(
            bank, general, plan, priors, needs_joints, evaluate_nets, lo_u, hi_u, stale_after_s
        )
    pick = picker(union)
    accepts = fast_admission(lo_u, hi_u, stale_after_s)
    sqrt = math.sqrt
    spreads = [p.spread if need else None for p, need in zip(priors, needs_joints, strict=True)]
    one_prior = len(priors) == 1
    p0, spread0 = (priors[0], spreads[0]) if one_prior else (None, None)
    new = tuple.__new__
    # A fit's direction: an input of the union, checked with it; else none (a fit raises).
    di = pos.get("direction", -1)

    def estimate(*args: Any, age_s: Any = None, **features: Any) -> dict[str, Estimate]:
        try:
            v = pick(features)
            if args:
                raise TypeError("inputs by position")
            if accepts(v, age_s):
                if evaluate_nets is not None:
                    nets_out = evaluate_nets(v)
                if one_prior:
                    total = p0.total(v)  # type: ignore[union-attr]
                    totals = [total]
                    joints = [None if spread0 is None else spread0(total)]
                else:
                    totals = [p.total(v) for p in priors]
                    joints = [
                        None if spread is None else spread(t)
                        for spread, t in zip(spreads, totals, strict=True)
                    ]
                direction = v[di] if di >= 0 else None
                result: dict[str, Estimate] = {}
                for target, est, ni, gi, joint, half, y_min, out_lo, out_hi in plan:
                    adjusted, weight, shift_var, fit = est._final  # adapt() changes it
                    if ni >= 0:
                        value = (nets_out[ni] + 1.0) * half + y_min
                        std = sqrt(nets_out[ni + 1]) * half
                    else:
                        value = std = 0.0
                    if adjusted:  # as in make_scalar_estimate
                        if gi < 0:
                            base = 0.0
                        elif joint is None:
                            base = totals[gi]
                        else:
                            base = joints[gi][joint]  # type: ignore[index]
                        value = base + weight * value
                        if weight != 1.0:
                            std = weight * std
                        std = sqrt(std * std + shift_var)
                        if fit is not None:
                            value, std = fit(value, std, direction)
                    if not out_lo <= value <= out_hi:  # the general path says why
                        raise ValueError(target)
                    result[target] = new(Estimate, (value, std, True, ""))
                return result
        except Exception:  # never raise in the loop: the general path reports it
            pass
        return general(*args, age_s=age_s, **features)

    return estimate


def _compiled_bank_path(
    bank: EstimatorBank,
    general: Any,
    plan: list[tuple[Any, ...]],
    priors: list[ScalarPrior],
    needs_joints: list[bool],
    evaluate_nets: Any,
    lo_u: tuple[float, ...],
    hi_u: tuple[float, ...],
    stale_after_s: float,
) -> Any:
    """:func:`_bank_fast_path`'s ``estimate`` with the compiled pass and last step: the pick and
    checks, one call for the networks, one from the inputs and the networks' outputs to the
    results (the priors, the weights, the intervals: ``rig._native.Finish``, remade when an
    estimator's ``_final`` changes)."""
    pick = picker(bank.inputs)
    accepts = fast_admission(lo_u, hi_u, stale_after_s)
    # The prior values in one tuple: per prior, its total, then its three joints if read.
    offsets, off = [], 0
    for need in needs_joints:
        offsets.append(off)
        off += 4 if need else 1
    ests = [est for _, est, *_ in plan]
    get_final = operator.attrgetter("_final")
    di = bank.inputs.index("direction") if "direction" in bank.inputs else -1

    def finisher(finals: tuple[Any, ...]) -> Any:
        specs = []
        for (_, _, ni, gi, joint, half, y_min, out_lo, out_hi), final in zip(
            plan, finals, strict=True
        ):
            if final is None:  # adapted with a fit the fast path does not take
                return None
            adjusted, weight, shift_var, fit = final
            bi = -1 if gi < 0 else offsets[gi] + (0 if joint is None else 1 + joint)
            specs.append(
                (ni, bi, half, y_min, adjusted, weight, shift_var, fit_spec(fit), out_lo, out_hi)
            )
        priors_spec = [prior_spec(p, need) for p, need in zip(priors, needs_joints, strict=True)]
        return native_finish(bank.targets, Estimate, priors_spec, specs)

    # [finals it was made for, finish]: adapt() makes a new _final, which remakes it.
    state: list[Any] = [None, None]

    def estimate(*args: Any, age_s: Any = None, **features: Any) -> dict[str, Estimate]:
        try:
            v = pick(features)
            if not args and accepts(v, age_s):
                finals = tuple(map(get_final, ests))
                if finals != state[0]:
                    state[:] = [finals, finisher(finals)]
                finish = state[1]
                if finish is not None:
                    nets_out = None if evaluate_nets is None else evaluate_nets(v)
                    # A fit's direction checked with the inputs; without one None (a fit raises).
                    return finish(v, nets_out, v[di] if di >= 0 else None)
        except Exception:  # never raise in the loop: the general path reports it
            pass
        return general(*args, age_s=age_s, **features)

    estimate.finish_state = state  # type: ignore[attr-defined]  # for bench_estimator
    return estimate
