"""``LiveEstimator.estimate`` and ``step`` never raise, whatever they are given (hypothesis).

Every estimator kind the rig loads is covered: the thesis's three inputs (fast path), one with an
extra input, the default angle models' kinematic prior (plain and with the tendon stretch)
with a session-shift std (its wrapper converts arrays, which must stay inside the guard), and an
estimator adapted to its session.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from pipeline import export
from pipeline.config import compose
from rig.estimator import Estimate, LiveEstimator
from rig.estimator.session_calibration import SessionFit
from rig.features import make_prior
from tests.helpers.estimator_inputs import VALUES
from tests.helpers.run_fixture import THESIS_FEATURES, make_run


@pytest.fixture(scope="module")
def estimators(tmp_path_factory: pytest.TempPathFactory) -> dict[str, LiveEstimator]:
    base = tmp_path_factory.mktemp("never-raises")
    out = {}
    for name, features in (
        ("seed", THESIS_FEATURES),
        ("direction", (*THESIS_FEATURES, "direction")),
    ):
        fx = make_run(base / name, epochs=10, features=features)
        out[name] = LiveEstimator.load(export.run(compose(fx.overrides()))["models"][0]["path"])
    finger = OmegaConf.to_container(compose([]).rig.finger, resolve=True)
    art = out["seed"].artifact
    for kind in ("kinematics", "kinematics_stretch"):
        assert make_prior(kind, art.target) is not None  # the prior applies to this target
        meta = {**art.meta, "prior": {"kind": kind, "finger": finger}, "session_shift_std": 0.7}
        out[kind] = LiveEstimator(dataclasses.replace(art, meta=meta))
    # Adapted to its session (rig.estimator.session_calibration): a curve over the deployed
    # estimate.
    fit = SessionFit(
        knots=(0.0, 60.0, 120.0), weights=(0.5, -1.0, 2.0, 0.3),
        cov=tuple(tuple(0.01 * (i == j) for j in range(4)) for i in range(4)),
        residual_sd=0.8, labels="camera", n_rows=100, n_bins=10,
    )  # fmt: skip
    out["calibrated"] = LiveEstimator(
        dataclasses.replace(art, meta=dict(out["kinematics"].artifact.meta))
    )
    out["calibrated"].adapt(fit)
    return out


_EXTRA = st.dictionaries(
    st.sampled_from(["direction", "photodiode_v", "flexor_stretch_mm", "extensor_stretch_mm"]),
    VALUES,
    max_size=4,
)


def _check(res: object, numbers: bool = True) -> None:
    """What every estimate holds: valid ones have a number and a std; one without a value
    (NaN) is invalid with a reason and std inf; with ``numbers`` false (an input that is no
    number) nothing is valid."""
    assert isinstance(res, Estimate)
    valid = np.asarray(res.valid, dtype=bool)
    value = np.asarray(res.value, dtype=np.float64)
    std = np.asarray(res.std, dtype=np.float64)
    reason = np.asarray(res.reason, dtype=str)
    if valid.any():  # what is called valid has a number and a std
        assert np.all(np.isfinite(np.broadcast_to(value, valid.shape)[valid]))
        assert np.all(np.isfinite(np.broadcast_to(std, valid.shape)[valid]))
    none = np.broadcast_to(np.isnan(value), valid.shape)
    assert not valid[none].any() and np.all(np.broadcast_to(std, valid.shape)[none] == np.inf)
    assert np.all(np.broadcast_to(reason, valid.shape)[~valid] != "")
    if not numbers:
        assert not valid.any(), res


def _number(v: object) -> bool:
    """Whether ``v`` is a reading: a real number or an array of them (not bool, str, ...)."""
    if isinstance(v, (str, bytes, bool, np.bool_, complex)) or v is None:
        return False
    try:
        return np.asarray(v).dtype.kind in "iuf"
    except Exception:  # ragged: invalid anyway, whatever it holds
        return True


@pytest.mark.parametrize(
    "kind", ["seed", "direction", "kinematics", "kinematics_stretch", "calibrated"]
)
@settings(
    max_examples=150,
    derandomize=True,  # the same examples every run
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(a=VALUES, b=VALUES, c=VALUES, age=st.one_of(st.none(), VALUES), extra=_EXTRA)
def test_estimate_never_raises(estimators, kind, a, b, c, age, extra) -> None:
    est = estimators[kind]
    given = {"flexor_mm": a, "extensor_mm": b, "intensity_ratio": c, **extra}
    numbers = all(_number(given[n]) for n in est.reads if n in given)
    numbers = numbers and (age is None or _number(age))
    _check(est.estimate(a, b, c, age_s=age, **extra), numbers)
    _check(est.estimate(age_s=age, **given), numbers)  # by name: the documented form


@pytest.mark.parametrize(
    ("kind", "key", "n"),
    [("seed", "age_s", 2), ("kinematics", "age_s", 2), ("direction", "direction", 5)],
)
def test_mismatched_array_shapes_are_an_invalid_estimate(estimators, kind, key, n) -> None:
    est = estimators[kind]
    ones = np.ones(3)
    extra = {"direction": np.ones(3)} if kind == "direction" else {}
    res = est.estimate(ones, ones, ones * 0.9, **{**extra, key: np.zeros(n)})
    assert not np.any(res.valid) and res.reason, res
    # The same call with matching shapes is fine (a real estimate, not a blanket refusal).
    res = est.estimate(ones, ones, ones * 0.9, **{**extra, key: np.zeros(3)})
    assert np.shape(res.value) == (3,) and not math.isnan(float(np.ravel(res.value)[0]))


@pytest.mark.parametrize("kind", ["seed", "kinematics_stretch"])
@settings(
    max_examples=60,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(now=st.one_of(st.none(), VALUES), extra=_EXTRA)
def test_step_never_raises(estimators, kind, now, extra) -> None:
    est = estimators[kind]
    fe = est.front_end
    if not fe.zeroed:  # zeroed once, then fed one sample of each stream
        assert not est.step(now, **extra).valid  # no samples yet: invalid, not an exception
        fe.rezero(0.0, 0.0, i0_counts=500.0, rest_loads=(10.0, 10.0))
        fe.update_motors(120.0, 40.0, 0.0, 30.0, 12.0)
        fe.update_photodiode(450.0, 0.0)
    _check(est.step(now, **extra))


def test_the_fixture_covers_the_prior_wrapper(estimators) -> None:
    # The prior kinds really go through the wrapper (an instance attribute), the plain kind not.
    assert "estimate" in vars(estimators["kinematics"])
    assert estimators["kinematics"].prior is not None and estimators["seed"].prior is None
    assert Path(estimators["seed"].artifact.path).name == "v1"


@pytest.mark.parametrize("kind", ["seed", "direction", "kinematics_stretch", "calibrated"])
def test_a_complex_input_is_refused_by_name(estimators, kind) -> None:
    # numpy's float conversion drops an imaginary part (with a warning): the estimate would
    # look valid. Warnings are errors here, so nothing may be cast on the way either.
    est = estimators[kind]
    art = est.artifact
    bounds = zip(est.inputs, art.train_min, art.train_max, strict=True)
    mid = {n: 0.5 * (lo + hi) for n, lo, hi in bounds}
    mid.setdefault("intensity_ratio", 0.9)
    # What the prior and the session fit read besides the network's inputs.
    read = [*(est.prior.inputs if est.prior is not None else ())]
    if est.calibration is not None or est.interval is not None:
        read.append("direction")
    mid.update({n: 0.01 for n in read if n not in mid})

    def call(feats: dict, age_s: object = None) -> Estimate:
        rest = {k: v for k, v in feats.items() if k not in THESIS_FEATURES}
        thesis = (feats[n] for n in THESIS_FEATURES)
        return est.estimate(*thesis, age_s=age_s, **rest)

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert call(mid).valid  # real, inside the range: a real estimate
        for name in (*dict.fromkeys([*est.inputs, *read]), "age_s"):
            for form in (lambda v: complex(v, 1.0), lambda v: np.array([v, v]) + 1j):
                base = float(mid.get(name, 0.01))
                if name == "age_s":
                    res = call(mid, age_s=form(base))
                else:
                    res = call({**mid, name: form(base)})
                assert not np.any(res.valid), (name, res)
                assert np.ravel(res.reason)[0] == f"complex input {name!r}", res
