"""Every target in one call: :class:`EstimatorBank`, and loading a session's bank.

:func:`load_all` (or :meth:`EstimatorBank.load`) loads the newest version of every target, or
with ``session=...`` that session's calibrated versions; the bank's ``estimate`` and ``step``
give each target what its own :class:`~rig.estimator.LiveEstimator` gives, through one front end
and one network pass. See docs/artifacts.md ("Every target in one call", "The scalar fast
path", "A session's bank").
"""

from __future__ import annotations

import math
import operator
import os
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from rig.estimator import mlp
from rig.estimator.artifact import (
    ArtifactError,
    calibrated_sessions,
    list_calibrated,
    list_versions,
    load_artifact,
)
from rig.estimator.front_end import StreamingFrontEnd
from rig.estimator.live import (
    DEFAULT_VALIDITY,
    Estimate,
    LiveEstimator,
    UncalibratedEstimate,
    _new_estimate,
)
from rig.estimator.mlp import BlockMLP, StackedMLP, native_evaluate
from rig.estimator.scalar_path import (
    SCALAR_TYPES,
    ScalarPrior,
    fast_admission,
    fit_spec,
    native_finish,
    picker,
    prior_spec,
)

__all__ = ["EstimatorBank", "load_all", "session_estimators", "session_folders"]


def load_all(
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
    rig.estimator.artifact.ArtifactError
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


class EstimatorBank:
    """Live estimators of several targets behind one front end (docs/artifacts.md).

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
    fast path's arithmetic, :func:`rig.estimator.scalar_path.make_scalar_estimate`)."""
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
    results (the priors, the weights, the intervals: ``rig.estimator._native.Finish``, remade when
    an estimator's ``_final`` changes)."""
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
