"""LiveEstimator: the numbers of the network, validity flags with reasons, and the front end."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipeline import export
from pipeline.config import compose
from rig.estimator import LiveEstimator
from rig.estimator.artifact import load_artifact
from rig.estimator.front_end import StreamingFrontEnd
from rig.estimator.mlp import mlp_predict_numpy
from rig.features import (
    direction_from_flexor_mm,
    i0_from_rest_counts,
    intensity_ratio_from_counts,
    photodiode_v_from_counts,
    tendon_mm_from_ticks,
)
from rig.kinematics import ticks_from_mm
from tests.helpers.run_fixture import THESIS_FEATURES, make_run

pytestmark = pytest.mark.numerics


def _export(root: Path, **kw) -> Path:
    fx = make_run(root, epochs=25, **kw)
    return Path(export.run(compose(fx.overrides()))["models"][0]["path"])


@pytest.fixture(scope="module")
def paths(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("estimator")
    return {
        "tanh": _export(base / "tanh"),
        "linear": _export(base / "linear", hidden_units=0),
        "direction": _export(base / "dir", features=(*THESIS_FEATURES, "direction")),
    }


@pytest.fixture(scope="module")
def est(paths: dict[str, Path]) -> LiveEstimator:
    return LiveEstimator.load(paths["tanh"])


def _inside(est: LiveEstimator, n: int, seed: int = 0) -> np.ndarray:
    """``n`` inputs inside the training range whose estimate is inside the labels' range (the
    box's corners pair travels the finger never shows together)."""
    a = est.artifact
    x = np.random.default_rng(seed).uniform(a.train_min, a.train_max, (20 * n, len(a.inputs)))
    mean = mlp_predict_numpy(x, a.params)
    lo, hi = est.output_range
    return x[(mean >= lo) & (mean <= hi)][:n]


@pytest.mark.parametrize("kind", ["tanh", "linear"])
def test_scalar_and_array_paths_reproduce_the_network(paths: dict[str, Path], kind: str) -> None:
    est = LiveEstimator.load(paths[kind])
    x = _inside(est, 50)
    mean, std = mlp_predict_numpy(x, est.artifact.params, return_std=True)
    res = est.estimate(x[:, 0], x[:, 1], x[:, 2])
    assert res.valid.all() and (res.reason == "").all()
    # Three code paths (batched kernel, scalar kernel, mlp_predict_numpy) sum in different
    # orders and BLAS splits them by thread count: agreement to rounding, not bit for bit.
    np.testing.assert_allclose(res.value, mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.std, std, rtol=1e-9, atol=1e-9)
    for i in range(0, 50, 7):
        one = est.estimate(*(float(v) for v in x[i]))
        assert isinstance(one.value, float) and one.valid is True and one.reason == ""
        assert one.value == pytest.approx(mean[i], rel=1e-9, abs=1e-9)
        assert one.std == pytest.approx(std[i], rel=1e-9, abs=1e-9)
    # numpy scalars and 0-d arrays give the same floats
    zero_d = est.estimate(np.float64(x[0, 0]), np.array(x[0, 1]), x[0, 2])
    assert isinstance(zero_d.value, float) and zero_d.value == pytest.approx(mean[0], rel=1e-9)


def test_arrays_keep_their_shape(est: LiveEstimator) -> None:
    x = _inside(est, 6).reshape(2, 3, 3)
    res = est.estimate(x[..., 0], x[..., 1], x[..., 2])
    assert res.value.shape == res.std.shape == res.valid.shape == res.reason.shape == (2, 3)
    res = est.estimate(x[0, :, 0], float(x[0, 0, 1]), float(x[0, 0, 2]))  # broadcast
    assert res.value.shape == (3,)


def test_nan_input_is_invalid_with_its_name(est: LiveEstimator) -> None:
    one = est.estimate(1.0, math.nan, 0.8)
    assert one.valid is False and "non-finite input extensor_mm" in one.reason
    assert math.isnan(one.value) and one.std == math.inf
    x = _inside(est, 4)
    x[2, 2] = np.inf
    res = est.estimate(x[:, 0], x[:, 1], x[:, 2])
    assert res.valid.tolist() == [True, True, False, True]
    assert res.reason[2] == "non-finite input intensity_ratio" and res.reason[0] == ""
    assert np.isnan(res.value[2]) and np.isfinite(res.value[[0, 1, 3]]).all()


def test_outside_the_training_range_widens_std_then_invalidates(est: LiveEstimator) -> None:
    art = est.artifact
    lo, hi = art.train_min, art.train_max
    span = hi - lo
    centre = (lo + hi) / 2
    k = est.std_widen_per_unit
    for frac, valid in ((0.0, True), (0.03, True), (0.2, False)):
        x = centre.copy()
        x[0] = hi[0] + frac * span[0]  # frac of the span outside: excess 2*frac half-spans
        _, base_std = mlp_predict_numpy(x[None], art.params, return_std=True)
        one = est.estimate(*(float(v) for v in x))
        # The inputs' rule (the box's centre may put the estimate past the labels: its own).
        assert ("out of training range:" not in one.reason) is valid
        assert one.std == pytest.approx(base_std[0] * (1 + k * 2 * frac), rel=1e-9)
        if not valid:
            assert one.reason.startswith("out of training range: flexor_mm=")
            assert np.isfinite(one.value)  # still given, flagged
        arr = est.estimate(x[None, 0], x[None, 1], x[None, 2])  # array path: other sum order
        assert arr.valid[0] == one.valid and arr.std[0] == pytest.approx(one.std, rel=1e-9)
    below = centre.copy()
    below[2] = lo[2] - 0.5 * span[2]
    assert "intensity_ratio" in est.estimate(*(float(v) for v in below)).reason


def test_stale_input_is_invalid_but_keeps_its_value(est: LiveEstimator) -> None:
    x = [float(v) for v in _inside(est, 1)[0]]
    fresh = est.estimate(*x, age_s=0.01)
    stale = est.estimate(*x, age_s=0.5)
    assert fresh.valid is True and stale.valid is False
    assert stale.reason.startswith("stale input: 0.500 s old")
    # The invalid path computes the same value by another route: equal to rounding.
    assert stale.value == pytest.approx(fresh.value, rel=1e-12)
    assert est.estimate(*x, age_s=math.nan).valid is False
    res = est.estimate(np.array([x[0]] * 3), x[1], x[2], age_s=np.array([0.0, 0.2, 0.05]))
    assert res.valid.tolist() == [True, False, True]
    lenient = LiveEstimator.load(est.artifact.path, stale_after_s=1.0)
    assert lenient.estimate(*x, age_s=0.5).valid is True


def test_extra_inputs_by_keyword(paths: dict[str, Path]) -> None:
    est = LiveEstimator.load(paths["direction"])
    assert est.inputs[-1] == "direction" and est.artifact.units[-1] == "1"
    x = _inside(est, 1)[0]
    missing = est.estimate(*(float(v) for v in x[:3]))
    assert missing.valid is False and missing.reason == "missing input 'direction'"
    x[3] = 1.0
    mean = mlp_predict_numpy(x[None], est.artifact.params)
    ok = est.estimate(*(float(v) for v in x[:3]), direction=1, photodiode_v=3.0)  # extra ignored
    assert ok.valid is True and ok.value == pytest.approx(mean[0], rel=1e-9)  # other path


@pytest.mark.parametrize(
    "args", [("a", 1.0, 0.8), (None, 1.0, 0.8), (np.ones(3), np.ones(2), 0.8), ([[1.0], 2], 1, 1)]
)
def test_garbage_never_raises(est: LiveEstimator, args: tuple) -> None:
    res = est.estimate(*args)
    assert res.valid is False and res.reason


def test_front_end_uses_the_align_functions(est: LiveEstimator) -> None:
    fe = StreamingFrontEnd.from_artifact(est.artifact)
    motor = fe.motor
    rest = (1234.0, -321.0)
    rest_counts = [812, 815, 990, 813, 811]  # one glitch: the median ignores it
    assert fe.rezero(*rest, rest_counts=rest_counts) == i0_from_rest_counts(rest_counts)
    rng = np.random.default_rng(3)
    flexor_mm = np.concatenate([np.linspace(0, 12, 40), np.linspace(12, 3, 30)])
    flexor_mm = flexor_mm + 0.01 * rng.normal(size=flexor_mm.size)
    flexor_ticks = np.round(ticks_from_mm(flexor_mm, motor)) + rest[0]
    extensor_ticks = np.round(ticks_from_mm(0.8 * flexor_mm, motor)) + rest[1]
    counts = rng.integers(500, 800, flexor_mm.size)
    directions = []
    for i in range(flexor_mm.size):
        fe.update_motors(flexor_ticks[i], extensor_ticks[i], t_s=0.01 * i)
        fe.update_photodiode(counts[i], t_s=0.01 * i + 0.002)
        f = fe.features(now_s=0.01 * i + 0.005)
        directions.append(f["direction"])
        assert f["flexor_mm"] == float(tendon_mm_from_ticks(flexor_ticks[i], rest[0], motor))
        assert f["extensor_mm"] == float(tendon_mm_from_ticks(extensor_ticks[i], rest[1], motor))
        i0 = fe.i0_counts
        assert f["intensity_ratio"] == float(intensity_ratio_from_counts(counts[i], i0))
        assert f["photodiode_v"] == float(photodiode_v_from_counts(counts[i], fe.board))
        assert f["age_s"] == pytest.approx(0.005)
    offline = direction_from_flexor_mm(tendon_mm_from_ticks(flexor_ticks, rest[0], motor))
    assert directions == offline.astype(float).tolist()
    assert min(directions) < -0.999 and directions[0] == 1.0  # turned to unloading


def test_the_front_end_turns_the_direction_as_the_model_was_trained(est: LiveEstimator) -> None:
    import dataclasses

    from rig.estimator.manifest import ArtifactError
    from rig.features import DIRECTION_SLIP_MM

    written = est.artifact.meta["front_end"]
    assert written["direction_slip_mm"] == DIRECTION_SLIP_MM > 0
    assert StreamingFrontEnd.from_artifact(est.artifact).tracker.slip_mm == DIRECTION_SLIP_MM
    # A model written before the direction turned read it as a sign: its front end does too.
    older = {k: v for k, v in written.items() if k != "direction_slip_mm"}
    art = dataclasses.replace(est.artifact, meta={**est.artifact.meta, "front_end": older})
    fe = StreamingFrontEnd.from_artifact(art)
    fe.rezero(0, 0, i0_counts=800.0)
    ticks = ticks_from_mm(np.array([0.0, 2.0, 1.9, 1.5]), fe.motor)
    seen = []
    for i, t in enumerate(ticks):
        fe.update_motors(t, 0, t_s=0.01 * i)
        fe.update_photodiode(700, t_s=0.01 * i)
        seen.append(fe.features()["direction"])
    assert seen == [1.0, 1.0, -1.0, -1.0]
    # A length that is no travel is refused at load, naming the key.
    for bad in (-0.1, float("nan"), "0.2", True):
        meta = {**est.artifact.meta, "front_end": {**written, "direction_slip_mm": bad}}
        with pytest.raises(ArtifactError, match=r"front_end\.direction_slip_mm"):
            StreamingFrontEnd.from_artifact(dataclasses.replace(est.artifact, meta=meta))


def test_step_runs_the_front_end_and_never_raises(est: LiveEstimator) -> None:
    est = LiveEstimator.load(est.artifact.path)
    res = est.step(now_s=0.0)
    assert res.valid is False and "not zeroed" in res.reason
    fe = est.front_end
    fe.rezero(100, 200, i0_counts=800.0)
    assert est.step(0.0).valid is False  # no samples since the re-zero
    centre = (est.artifact.train_min + est.artifact.train_max) / 2
    ticks = ticks_from_mm(centre[:2], fe.motor) + np.array([100, 200])
    fe.update_motors(ticks[0], ticks[1], t_s=1.0)
    fe.update_photodiode(centre[2] * 800.0, t_s=1.0)
    res = est.step(now_s=1.02)
    feats = fe.features(1.02)
    direct = est.estimate(feats["flexor_mm"], feats["extensor_mm"], feats["intensity_ratio"])
    assert res.valid is True and res.value == direct.value
    stale = est.step(now_s=1.5)
    assert stale.valid is False and stale.reason.startswith("stale input")
    fe.update_photodiode("garbage", t_s=1.5)
    assert est.step(1.5).reason == "non-finite input intensity_ratio"
    with pytest.raises(ValueError, match="I0"):
        fe.rezero(0, 0, rest_counts=[0, 0, 0])  # LED off: refused, previous zero kept
    assert fe.i0_counts == 800.0 and fe.rest_ticks == (100.0, 200.0)


def test_load_refuses_unexpected_inputs(paths: dict[str, Path]) -> None:
    from rig.estimator.artifact import ArtifactError

    with pytest.raises(ArtifactError, match="input-name mismatch"):
        LiveEstimator.load(paths["direction"], expect_inputs=THESIS_FEATURES)
    assert load_artifact(paths["tanh"], expect_inputs=THESIS_FEATURES).inputs == THESIS_FEATURES


def test_the_fast_path_behaves_like_the_class_method(est: LiveEstimator) -> None:
    x = [float(v) for v in _inside(est, 1)[0]]
    span = est.artifact.train_max - est.artifact.train_min
    cases = [
        (x, {}),
        (x, {"age_s": 0.05}),
        (x, {"age_s": 0.5}),
        ([x[0] + 2 * span[0], x[1], x[2]], {}),
        ([math.nan, x[1], x[2]], {}),
        ([x[0], x[1], np.float32(x[2])], {}),
    ]
    for args, kw in cases:
        fast = est.estimate(*args, **kw)
        general = LiveEstimator.estimate(est, *args, **kw)
        assert fast.valid == general.valid and fast.reason == general.reason
        # Two implementations of the same arithmetic: equal to rounding, not bit for bit.
        assert fast.value == pytest.approx(general.value, rel=1e-9, abs=1e-12, nan_ok=True)
        assert fast.std == pytest.approx(general.std, rel=1e-9, abs=1e-12)
