"""Every exported target in one call: live estimators sharing one front end and one network pass.

``bank = EstimatorBank.load("models")`` loads the newest version of every target under
``models/`` (each verified, :func:`rig.artifact.load_artifact`) and returns an
:class:`EstimatorBank`:

* ``bank.estimate(age_s=..., **features)`` takes the union of the artifacts' inputs by name
  (``bank.inputs``) and returns ``{target: Estimate}``, each with ``value``, ``std``, ``valid``
  and ``reason`` exactly as that target's :class:`~rig.estimator.LiveEstimator` gives them;
* ``bank.step(now_s, **extra)`` makes the features once from the raw readings through the
  shared :class:`~rig.front_end.StreamingFrontEnd` (``bank.front_end``; every artifact must
  record the same front-end parameters) and estimates every target from them.

Why a bank: a controller that wants all five targets otherwise makes five calls, each
repeating the front end and dispatching six small numpy calls for its network. Here the
networks of all targets are evaluated together (:class:`rig.mlp.StackedMLP`: one
matrix-vector product for every hidden layer, one batched product with the covariances), then
each target's own estimator turns its network's output and variance into the estimate with its
own rules (validity, prior, session shift or session calibration:
``LiveEstimator._net_estimate`` and its ``_adjust_scalar``), so the bank follows whatever the
estimator computes per target, also after ``bank[target].adapt(fit)``. Anything but
finite scalar inputs (arrays, NaN, a missing input, a linear network) goes through each
target's ``estimate`` itself. Never raises in the loop. Numpy only.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rig.artifact import ArtifactError, list_versions, load_artifact
from rig.estimator import SCALAR_TYPES, Estimate, LiveEstimator, _picker
from rig.front_end import StreamingFrontEnd
from rig.mlp import StackedMLP

__all__ = ["EstimatorBank", "load_bank"]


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
        self._plan = [(e.target, e, _picker([pos[n] for n in e.inputs])) for e in self._stacked_est]
        self._linear = [e for e in estimators if e._k.h == 0]

    @classmethod
    def load(
        cls,
        root: str | os.PathLike[str] = "models",
        targets: list[str] | tuple[str, ...] | None = None,
        **rules: float,
    ) -> EstimatorBank:
        """The newest version of every target under ``root`` (or of ``targets``), verified.

        ``rules`` override every artifact's validity rules (see :class:`LiveEstimator`).

        Raises
        ------
        ArtifactError
            If ``root`` has no target with a version, a named target has none, or an
            artifact fails verification.
        """
        root = Path(root)
        if targets is None:
            found = (
                sorted(p.name for p in root.iterdir() if list_versions(p)) if root.is_dir() else []
            )
            if not found:
                raise ArtifactError(f"{root}: no model targets with a version (run `make export`)")
            targets = found
        estimators = []
        for t in targets:
            versions = list_versions(root / t)
            if not versions:
                raise ArtifactError(f"{root / t}: no model versions (run `make export`)")
            estimators.append(LiveEstimator(load_artifact(versions[-1][1]), **rules))
        return cls(estimators)

    def __getitem__(self, target: str) -> LiveEstimator:
        return self.estimators[target]

    def __iter__(self) -> Iterator[str]:
        return iter(self.targets)

    def __len__(self) -> int:
        return len(self.targets)

    # ---------------------------------------------------------------------- estimate
    def estimate(self, *, age_s: Any = None, **features: Any) -> dict[str, Estimate]:
        """Every target from the union of inputs by name; never raises.

        Parameters
        ----------
        age_s
            Seconds since the inputs were sampled; ``None``: not checked.
        **features
            The inputs by name (``bank.inputs``); names no target takes are ignored.

        Returns
        -------
        dict
            ``{target: Estimate}`` in ``bank.targets`` order; floats for scalar inputs,
            arrays of the inputs' broadcast shape otherwise.
        """
        try:
            stack = self._stack
            if stack is not None and (age_s is None or type(age_s) in SCALAR_TYPES):
                z, z_neg = stack.z, stack.z_neg
                values = [features[n] for n in self.inputs]  # missing: the general path says so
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
                        result[target] = e if adjust is None else adjust(e, features)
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
        missing = [n for n in est.inputs if n not in features]
        if missing:
            return est._fail(features, f"missing input {', '.join(repr(m) for m in missing)}")
        feats = dict(features)
        thesis = [feats.pop(n, math.nan) for n in ("flexor_mm", "extensor_mm", "intensity_ratio")]
        return est.estimate(*thesis, age_s=age_s, **feats)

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
            return {t: Estimate(math.nan, math.inf, False, str(exc)) for t in self.targets}
        age = feats.pop("age_s")
        feats.update(extra)
        return self.estimate(age_s=age, **feats)

    def __repr__(self) -> str:
        items = ", ".join(f"{t} {e.version}" for t, e in self.estimators.items())
        return f"EstimatorBank({items}; inputs={list(self.inputs)})"


def load_bank(
    root: str | os.PathLike[str] = "models",
    targets: list[str] | tuple[str, ...] | None = None,
    **rules: float,
) -> EstimatorBank:
    """:meth:`EstimatorBank.load` ."""
    return EstimatorBank.load(root, targets, **rules)
