"""EstimatorBank: every exported target in one call, the same numbers as each target's estimator."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import rig.estimator.mlp
from rig.estimator import Estimate, EstimatorBank, LiveEstimator, load_all
from rig.estimator.artifact import ArtifactError
from rig.estimator.mlp import BlockMLP, PreparedMLP, StackedMLP, native_evaluate
from rig.estimator.session_calibration import SessionFit
from rig.kinematics import ticks_from_mm
from tests.helpers.estimator_inputs import VALUES
from tests.helpers.shipped_models import ANGLE_FEATURES, TARGETS

pytestmark = pytest.mark.numerics


@pytest.fixture(scope="module")
def shipped(twin_processed: Path, shipped_models: Path) -> dict:
    """The default model's shape, small (:mod:`tests.helpers.shipped_models`), and real rows."""
    # Real rows to feed it: the processed sessions, every 7th row.
    rows = pd.concat([pd.read_parquet(f) for f in sorted(twin_processed.glob("*.parquet"))])
    return {"models": shipped_models / "models", "rows": rows.iloc[::7].reset_index(drop=True)}


@pytest.fixture(scope="module")
def bank(shipped: dict) -> EstimatorBank:
    return load_all(shipped["models"])


def _feats(bank: EstimatorBank, rows: pd.DataFrame, i: int) -> dict[str, float]:
    return {n: float(rows[n].iloc[i]) for n in bank.inputs}


def _alone(est: LiveEstimator, feats: dict, **kw):
    rest = {k: v for k, v in feats.items() if k not in ("flexor_mm", "extensor_mm")}
    ratio = rest.pop("intensity_ratio", math.nan)
    return est.estimate(feats["flexor_mm"], feats["extensor_mm"], ratio, **rest, **kw)


def _same(a, b) -> None:
    """One estimate as the target's own estimator gives it (the network pass is another sum
    order, so to rounding)."""
    assert a.valid == b.valid and a.reason == b.reason
    np.testing.assert_allclose(a.value, b.value, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.std, b.std, rtol=1e-9, atol=1e-9)


def test_load_all_takes_every_target_and_the_union_of_inputs(bank: EstimatorBank) -> None:
    assert sorted(bank.targets) == sorted(TARGETS) and len(bank) == 5
    assert set(bank.inputs) == set(ANGLE_FEATURES.split(",")) | {"intensity_ratio"}
    assert bank["theta_pip_deg"].prior is not None and bank["force_n"].prior is None
    assert bank["theta_total_deg"].session_shift_std > 0.0
    # One front end for all: a sample fed to the bank is every estimator's sample.
    assert all(bank[t].front_end is bank.front_end for t in bank)


def test_scalar_estimates_are_each_targets_own(bank: EstimatorBank, shipped: dict) -> None:
    rows = shipped["rows"]
    for i in range(0, len(rows), max(1, len(rows) // 25)):
        feats = _feats(bank, rows, i)
        got = bank.estimate(age_s=0.01, **feats)
        assert list(got) == list(bank.targets)
        for t in bank:
            assert isinstance(got[t].value, float) and isinstance(got[t].valid, bool)
            _same(got[t], _alone(bank[t], feats, age_s=0.01))


def test_arrays_go_through_each_estimator(bank: EstimatorBank, shipped: dict) -> None:
    rows = shipped["rows"].iloc[:40]
    feats = {n: rows[n].to_numpy() for n in bank.inputs}
    got = bank.estimate(**feats)
    for t in bank:
        assert got[t].value.shape == (40,) and got[t].valid.shape == (40,)
        want = _alone(bank[t], feats)
        np.testing.assert_array_equal(got[t].valid, want.valid)
        np.testing.assert_allclose(got[t].value, want.value, rtol=1e-9, atol=1e-9)
        # ... and row by row they are the scalar calls' numbers.
        one = bank.estimate(**{n: float(v[11]) for n, v in feats.items()})[t]
        assert one.value == pytest.approx(float(got[t].value[11]), rel=1e-9, abs=1e-9)


def test_bad_inputs_flag_only_the_targets_that_read_them(
    bank: EstimatorBank, shipped: dict
) -> None:
    feats = _feats(bank, shipped["rows"], 3)
    cases = [
        {"intensity_ratio": math.nan},  # only force reads the light
        {"flexor_load": math.inf},
        {"flexor_mm": feats["flexor_mm"] + 100.0},  # far outside the training range
        {"direction": None},  # not a number
    ]
    for change in cases:
        bad = {**feats, **change}
        got = bank.estimate(**bad)
        for t in bank:
            _same(got[t], _alone(bank[t], bad))
    got = bank.estimate(**{**feats, "intensity_ratio": math.nan})
    assert (
        got["force_n"].valid is False
        and "non-finite input intensity_ratio" in got["force_n"].reason
    )
    assert got["theta_total_deg"].valid is True
    far = bank.estimate(**{**feats, "flexor_mm": feats["flexor_mm"] + 100.0})
    assert all(far[t].reason.startswith("out of training range: flexor_mm=") for t in bank)
    stale = bank.estimate(age_s=0.5, **feats)
    assert all(stale[t].reason.startswith("stale input: 0.500 s old") for t in bank)


def test_a_missing_input_is_named_for_the_targets_that_need_it(
    bank: EstimatorBank, shipped: dict
) -> None:
    feats = _feats(bank, shipped["rows"], 5)
    del feats["intensity_ratio"]
    got = bank.estimate(**feats)
    assert (
        got["force_n"].valid is False and got["force_n"].reason == "missing input 'intensity_ratio'"
    )
    for t in TARGETS[:4]:
        _same(got[t], _alone(bank[t], feats))
        assert got[t].valid is True


def test_step_reads_the_raw_samples_once_for_every_target(
    bank: EstimatorBank, shipped: dict
) -> None:
    before = bank.step(now_s=0.0)
    assert all(not e.valid and "not zeroed" in e.reason for e in before.values())
    fe = bank.front_end
    fe.rezero(1000, -200, i0_counts=800.0, rest_loads=(12.0, 10.0))
    row = shipped["rows"].iloc[7]
    fe.update_motors(
        1000 + int(ticks_from_mm(float(row["flexor_mm"]))),
        -200 + int(ticks_from_mm(float(row["extensor_mm"]))),
        t_s=2.0,
        flexor_load=14.0,
        extensor_load=9.0,
    )
    fe.update_photodiode(700, t_s=2.005)
    got = bank.step(now_s=2.01)
    feats = fe.features(now_s=2.01)
    age = feats.pop("age_s")
    direct = bank.estimate(age_s=age, **feats)
    for t in bank:
        _same(got[t], direct[t])
        _same(got[t], bank[t].step(now_s=2.01))  # the target's own step: the same samples


def test_a_bank_needs_one_front_end_and_distinct_targets(
    bank: EstimatorBank, tmp_path: Path
) -> None:
    a = bank["force_n"]  # no prior: the copy may take another target name
    meta = {
        **a.artifact.meta,
        "front_end": {**a.artifact.meta["front_end"], "direction_deadband_mm": 9.0},
    }
    other = LiveEstimator(dataclasses.replace(a.artifact, target="force_other_n", meta=meta))
    with pytest.raises(ArtifactError, match="front end"):
        EstimatorBank([a, other])
    with pytest.raises(ArtifactError, match="more than once"):
        EstimatorBank([a, a])
    with pytest.raises(ArtifactError, match="no model targets"):
        EstimatorBank.load(tmp_path)
    with pytest.raises(ArtifactError, match="no model versions"):
        EstimatorBank.load(tmp_path, targets=["theta_total_deg"])


def test_a_target_adapted_to_its_session_is_adapted_in_the_bank(shipped: dict) -> None:
    from rig.estimator.session_calibration import SessionFit

    bank = load_all(shipped["models"])  # its own: adapting changes it
    fit = SessionFit(
        knots=(0.0, 60.0, 120.0), weights=(0.8, -0.4, 0.3, 0.2),
        cov=tuple(tuple(0.01 * (i == j) for j in range(4)) for i in range(4)),
        residual_sd=0.5, labels="camera", n_rows=100, n_bins=10,
    )  # fmt: skip
    feats = _feats(bank, shipped["rows"], 9)
    before = bank.estimate(**feats)["theta_pip_deg"]
    bank["theta_pip_deg"].adapt(fit)
    got = bank.estimate(**feats)
    _same(got["theta_pip_deg"], _alone(bank["theta_pip_deg"], feats))
    assert got["theta_pip_deg"].value != pytest.approx(before.value, abs=1e-6)  # it did change
    _same(got["theta_dip_deg"], _alone(bank["theta_dip_deg"], feats))  # the others did not


def _random_networks(
    rng: np.random.Generator, shapes: tuple[tuple[int, list[int]], ...]
) -> tuple[list[PreparedMLP], list[list[int]]]:
    """Seeded networks of ``(hidden_units, columns)``; ``hidden_units`` 0 is a linear one."""
    kernels, columns = [], []
    for h, cols in shapes:
        d = len(cols)
        n_p = h * (d + 1) + h + 1 if h else d + 1
        q = rng.normal(size=(n_p, n_p))
        params = {
            "hidden_units": h,
            "W1": rng.normal(size=(1, h, d)),
            "b1": rng.normal(size=(1, h)),
            "W2": rng.normal(size=(1, h if h else d)),
            "b2": rng.normal(size=1),
            "beta": np.array([50.0]),
            "covariance": (q @ q.T / n_p)[None],
            "x_min": rng.uniform(-2, 0, d),
            "x_max": rng.uniform(1, 3, d),
            "y_min": np.array([-5.0]),
            "y_max": np.array([7.0]),
        }
        kernels.append(PreparedMLP(params))
        columns.append(cols)
    return kernels, columns


def test_the_compiled_pass_is_built() -> None:
    # The install builds rig/estimator/_native.c; a missing compiler leaves the numpy path,
    # which is correct but slower: the dev install must not do so silently.
    assert rig.estimator.mlp.NATIVE is not None, (
        "rig.estimator._native was not built: pip install -e ."
    )


def test_the_compiled_pass_equals_each_prepared_network() -> None:
    rng = np.random.default_rng(5)
    n_union = 6
    shapes = ((3, [0, 2, 5]), (8, [1, 0, 3, 4, 2]), (0, [4, 1]), (1, [5]))
    kernels, columns = _random_networks(rng, shapes)
    evaluate = native_evaluate(kernels, columns, n_union)
    assert evaluate is not None
    for _ in range(30):
        x = rng.uniform(-2, 3, n_union)
        # Floats, ints and numpy scalars, as the fast path lets them through.
        values = (*x[:4].tolist(), int(np.rint(x[4])), np.float64(x[5]))
        x = np.array([float(v) for v in values])
        got = evaluate(values)
        assert len(got) == 2 * len(kernels)
        for i, (k, cols) in enumerate(zip(kernels, columns, strict=True)):
            k.z[: k.d] = x[cols]
            if k.h:
                k.z_neg[: k.d] = -x[cols]
            want_out, want_var = k.evaluate()
            # C's sums in another order than numpy's BLAS: to rounding.
            assert got[2 * i] == pytest.approx(want_out, rel=1e-10, abs=1e-12)
            assert got[2 * i + 1] == pytest.approx(want_var, rel=1e-10, abs=1e-12)
    with pytest.raises(ValueError, match="4 values, 6 expected"):
        evaluate((1.0, 2.0, 3.0, 4.0))
    with pytest.raises(TypeError):
        evaluate((1.0, "2", 3.0, 4.0, 5.0, 6.0))
    with pytest.raises(ValueError, match="reads column 6 of 6"):
        native_evaluate(kernels[:1], [[0, 1, 6]], n_union)
    with pytest.raises(ValueError, match="weights must be"):
        native_evaluate(kernels[:1], [[0, 1]], n_union)


@pytest.mark.parametrize("layout", [StackedMLP, BlockMLP])
def test_stacked_networks_equal_each_prepared_network(layout: type) -> None:
    rng = np.random.default_rng(3)
    n_union = 6
    kernels, columns = _random_networks(rng, ((3, [0, 2, 5]), (5, [1, 0, 3, 4]), (2, [5])))
    stack = layout(kernels, columns, n_union)
    for _ in range(20):
        x = rng.uniform(-2, 3, n_union)
        stack.z[:n_union], stack.z_neg[:n_union] = x, -x
        outs, variances = stack.evaluate()
        for k, cols, out, var in zip(kernels, columns, outs, variances, strict=True):
            k.z[: k.d], k.z_neg[: k.d] = x[cols], -x[cols]
            want_out, want_var = k.evaluate()
            assert out == pytest.approx(want_out, rel=1e-10, abs=1e-12)
            assert var == pytest.approx(want_var, rel=1e-10, abs=1e-12)
    with pytest.raises(ValueError, match="takes 3 inputs"):
        layout(kernels[:1], [[0, 1]], n_union)


# --------------------------------------------------------------------------------------------
# The scalar fast path (rig.estimator.scalar_path) against the array path, on every estimator kind.
#
# Tolerance: the fast path sums in another order (Python floats for the prior, the weight and
# the session fit; one block-diagonal product for the bank's networks) than the array path
# (numpy's interp, einsum and BLAS over rows), so the two agree to rounding, not bit for bit:
# rel and abs 1e-9 (seen: a few 1e-15).


def _variant(est: LiveEstimator, **meta: object) -> LiveEstimator:
    return LiveEstimator(dataclasses.replace(est.artifact, meta={**est.artifact.meta, **meta}))


_FIT = SessionFit(
    knots=(0.0, 30.0, 60.0, 120.0), weights=(0.8, -0.4, 0.3, 1.1, 0.2),
    cov=tuple(tuple(0.01 * (i == j) + 0.002 for j in range(5)) for i in range(5)),
    residual_sd=0.5, labels="camera", n_rows=100, n_bins=10,
)  # fmt: skip


@pytest.fixture(scope="module")
def kinds(bank: EstimatorBank) -> dict[str, LiveEstimator]:
    """Every kind of scalar estimate: a prior at weight 0 (the prior alone), 0.25 and 1, with
    and without a session shift, calibrated; no prior with a shift, and the bare network; and
    the uncalibrated session interval, with a prior and without. The shift kinds are artifacts
    written before the interval (no session prior), whose std the constant shift widens."""
    pip, force = bank["theta_pip_deg"], bank["force_n"]

    def legacy(est: LiveEstimator, **meta: object) -> LiveEstimator:
        return _variant(est, session_calibration_prior=None, **meta)

    out = {
        "prior w0 + shift": legacy(pip, correction_weight=0.0, session_shift_std=2.0),
        "prior w0.25 + shift": legacy(pip, correction_weight=0.25, session_shift_std=2.0),
        "prior w1": legacy(pip, correction_weight=1.0, session_shift_std=0.0),
        "total prior w0.5": legacy(
            bank["theta_total_deg"], correction_weight=0.5, session_shift_std=1.0
        ),
        "network + shift": legacy(force, session_shift_std=0.3),
        "network": legacy(force, session_shift_std=0.0),
        "network calibrated": legacy(force, session_shift_std=0.3),
        "prior calibrated": legacy(pip, correction_weight=0.25, session_shift_std=2.0),
        "prior w0 calibrated": legacy(pip, correction_weight=0.0, session_shift_std=2.0),
        "prior w0.25 + interval": _variant(pip, correction_weight=0.25),
        "network + interval": _variant(force),
    }
    assert out["prior w0.25 + interval"].interval is not None
    assert out["network + interval"].interval is not None
    for name in ("network calibrated", "prior calibrated", "prior w0 calibrated"):
        out[name].adapt(_FIT)
    return out


def _cases(names: tuple[str, ...], los: dict, his: dict, n_inside: int = 12) -> list[dict]:
    """Seeded inputs: inside the range, on its bounds, just outside (within the margin), far
    outside, NaN, infinities, ints, numpy scalars, bool, stale and NaN ages."""
    rng = np.random.default_rng(16)
    inside = [{n: float(rng.uniform(los[n], his[n])) for n in names} for _ in range(n_inside)]
    cases: list[dict] = [{"feats": f, "age_s": None} for f in inside]
    f0, first, last = inside[0], names[0], names[-1]
    span = {n: his[n] - los[n] for n in names}
    for change in (
        {first: los[first]},
        {last: his[last]},
        {first: his[first] + 0.02 * span[first]},  # valid, std widened
        {last: los[last] - 0.5 * span[last]},  # invalid
        {first: math.nan},
        {last: math.inf},
        {first: -math.inf},
        {first: round(f0[first])},  # an int
        {first: np.float32(f0[first]), last: np.float64(f0[last])},
        {last: True},
    ):
        cases.append({"feats": {**f0, **change}, "age_s": None})
    for age in (0.01, 0.1, 0.5, math.nan, np.float64(0.02), 0):
        cases.append({"feats": inside[1], "age_s": age})
    return cases


def _ranges(ests: list[LiveEstimator]) -> tuple[dict, dict]:
    """The inputs' tightest training range over ``ests``."""
    los: dict[str, float] = {}
    his: dict[str, float] = {}
    for e in ests:
        for n, lo, hi in zip(e.inputs, e.artifact.train_min, e.artifact.train_max, strict=True):
            los[n], his[n] = max(los.get(n, -math.inf), lo), min(his.get(n, math.inf), hi)
    return los, his


def _same_as_row(fast, arr) -> None:
    """A scalar estimate equals row 0 of the array path's (1,) estimate."""
    assert isinstance(fast.value, float) and isinstance(fast.std, float), fast
    assert fast.valid == bool(arr.valid[0]) and fast.reason == str(arr.reason[0]), (fast, arr)
    np.testing.assert_allclose(fast.value, arr.value[0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast.std, arr.std[0], rtol=1e-9, atol=1e-9)


def _row(feats: dict, age_s: object) -> tuple[dict, object]:
    arrays = {n: np.array([v]) for n, v in feats.items()}
    return arrays, None if age_s is None else np.array([age_s])


@pytest.fixture(params=["compiled", "numpy"])
def network_pass(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """The fast path's network pass: the compiled one, or the numpy one an install without a
    compiler has (estimators built inside the test take it)."""
    if request.param == "numpy":
        monkeypatch.setattr(rig.estimator.mlp, "NATIVE", None)
    return request.param


def _rebuilt(est: LiveEstimator) -> LiveEstimator:
    """The same estimator made anew (so it takes the current network pass)."""
    out = LiveEstimator(est.artifact)
    if est.calibration is not None:
        out.adapt(est.calibration)
    return out


def test_the_fast_path_equals_the_array_path_for_every_kind_and_input(
    kinds: dict[str, LiveEstimator], network_pass: str
) -> None:
    kinds = {kind: _rebuilt(est) for kind, est in kinds.items()}
    for kind, est in kinds.items():
        assert est._final is not None, kind  # the fast path is installed
        los, his = _ranges([est])
        for case in _cases(est.inputs, los, his):
            feats, age = case["feats"], case["age_s"]
            fast = _alone(est, {**feats, "intensity_ratio": feats.get("intensity_ratio", 0.5)},
                          age_s=age)  # fmt: skip
            arrays, age_arr = _row(feats, age)
            arrays.setdefault("intensity_ratio", np.array([0.5]))
            _same_as_row(fast, _alone(est, arrays, age_s=age_arr))
    # What the kinds cover: the prior's weight, the shift and the fit change the estimate.
    x = _cases(kinds["prior w0 + shift"].inputs, *_ranges([kinds["prior w0 + shift"]]))[0]
    feats = {**x["feats"], "intensity_ratio": 0.5}
    w0, w25, cal = (_alone(kinds[k], feats) for k in ("prior w0 + shift", "prior w0.25 + shift",
                                                       "prior calibrated"))  # fmt: skip
    assert w0.std == pytest.approx(2.0) and w0.value != pytest.approx(w25.value, abs=1e-6)
    assert cal.value != pytest.approx(w25.value, abs=1e-6) and w25.valid and cal.valid


def test_a_prior_at_weight_zero_needs_no_network_pass(kinds: dict[str, LiveEstimator]) -> None:
    est = kinds["prior w0 + shift"]
    feats = {**_cases(est.inputs, *_ranges([est]))[0]["feats"], "intensity_ratio": 0.5}
    est._k.pre[:] = math.nan  # the hidden layer's buffer: any network pass overwrites it
    got = _alone(est, feats)
    assert got.valid and np.isnan(est._k.pre).all()
    # Its value is the prior's, its std the session shift alone (the network's weight is 0).
    p = est.prior
    assert p is not None
    assert got.value == pytest.approx(float(p(*(feats[n] for n in p.inputs))), abs=1e-9)
    assert got.std == 2.0
    # Outside the range the general path runs the network (its widened std is still weighted 0).
    far = _alone(est, {**feats, "flexor_mm": feats["flexor_mm"] + 100.0})
    assert not far.valid and far.std == 2.0 and not np.isnan(est._k.pre).any()


@pytest.mark.parametrize("weights", [(0.0, 0.0, 0.25, 0.0), (0.5, 0.25, 1.0, 0.0)])
def test_the_banks_fast_path_equals_each_target_and_the_array_path(
    bank: EstimatorBank, weights: tuple[float, ...], network_pass: str
) -> None:
    # The shipped shape (three angle targets on the prior alone: two networks, one block pass)
    # and one where four networks count (the batched pass).
    angles = ("theta_total_deg", "theta_dip_deg", "theta_mcp_deg", "theta_pip_deg")
    ests = [_variant(bank[t], correction_weight=w) for t, w in zip(angles, weights, strict=True)]
    b = EstimatorBank([*ests, _variant(bank["force_n"])])
    b["theta_dip_deg"].adapt(_FIT)  # a calibrated target in the bank
    los, his = _ranges(list(b.estimators.values()))
    for case in _cases(b.inputs, los, his):
        feats, age = case["feats"], case["age_s"]
        got = b.estimate(age_s=age, **feats)
        arrays, age_arr = _row(feats, age)
        rows = b.estimate(age_s=age_arr, **arrays)
        for t in b:
            _same_as_row(got[t], rows[t])
            _same(got[t], _alone(b[t], feats, age_s=age))


@settings(max_examples=120, derandomize=True, deadline=None)
@given(
    data=st.dictionaries(
        st.sampled_from([*ANGLE_FEATURES.split(","), "intensity_ratio", "unused"]),
        VALUES,
        min_size=0,
        max_size=8,
    ),
    age=st.one_of(st.none(), VALUES),
    inside=st.booleans(),
)
def test_the_bank_never_raises(bank: EstimatorBank, data: dict, age: object, inside: bool) -> None:
    # Garbage over a row inside every range (so the fast path's checks see it), or alone.
    los, his = _ranges(list(bank.estimators.values()))
    base = {n: 0.5 * (los[n] + his[n]) for n in bank.inputs} if inside else {}
    got = bank.estimate(age_s=age, **{**base, **data})
    assert list(got) == list(bank.targets)
    for e in got.values():
        assert isinstance(e, Estimate)
        valid = np.asarray(e.valid, dtype=bool)
        if valid.any():  # what is called valid has a number and a std
            assert np.all(np.isfinite(np.asarray(e.value, dtype=np.float64)[valid]))
            assert np.all(np.isfinite(np.asarray(e.std, dtype=np.float64)[valid]))


def test_the_uncalibrated_interval_follows_the_estimate_and_old_artifacts_keep_the_shift(
    bank: EstimatorBank, shipped: dict
) -> None:
    from rig.estimator.session_calibration import INTERVAL_MODES

    est = bank["theta_pip_deg"]
    assert est.interval is not None and not est.calibrated
    feats = _feats(bank, shipped["rows"], 9)
    got = bank.estimate(**feats)["theta_pip_deg"]
    # The bank's fast path and the estimator's own agree (the interval is the estimator's).
    _same(got, _alone(est, feats))
    # A model.json written before the interval (no `uncalibrated` entry, no new keys): the
    # same network and value, the std the constant session shift.
    meta = dict(est.artifact.meta)
    old = {k: v for k, v in meta["session_calibration_prior"].items()
           if k not in ("knot_sd", "interval_scale", "bin_noise_sd")}  # fmt: skip
    old["residual_sd"] = {m: v for m, v in old["residual_sd"].items() if m in INTERVAL_MODES[1:]}
    legacy = LiveEstimator(
        dataclasses.replace(est.artifact, meta={**meta, "session_calibration_prior": old})
    )
    assert legacy.interval is None
    bare = LiveEstimator(
        dataclasses.replace(
            est.artifact,
            meta={**meta, "session_calibration_prior": None, "session_shift_std": 0.0},
        )
    )
    e_old, e_net = _alone(legacy, feats), _alone(bare, feats)
    assert e_old.value == pytest.approx(got.value, abs=1e-9)
    assert e_old.std == pytest.approx(math.hypot(e_net.std, est.session_shift_std), rel=1e-9)
    # The interval itself: the prior predictive at the estimate, on top of the network's std.
    want = est.interval.apply(got.value, e_net.std, feats.get("direction", 0.0))[1]
    assert got.std == pytest.approx(want, rel=1e-9)
