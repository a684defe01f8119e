"""The estimator's API cannot be misused: inputs by name, unused ones ignored, missing ones and
mix-ups invalid with the reason, no coercion of what is no number, one std without a value, and
estimates beyond the training labels flagged."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import rig.estimator.mlp
from rig.estimator import LiveEstimator, load_all
from tests.helpers.shipped_models import FIT_ON, SESSION, TARGETS


@pytest.fixture(scope="module")
def models(shipped_models: Path) -> Path:
    return shipped_models / "models"


@pytest.fixture(scope="module")
def rows(twin_processed: Path) -> pd.DataFrame:
    return pd.read_parquet(twin_processed / f"{FIT_ON}.parquet").iloc[::11].reset_index(drop=True)


@pytest.fixture(scope="module", params=["base", "calibrated"])
def bank(request, models: Path):
    session = SESSION if request.param == "calibrated" else None
    return load_all(models, session=session)


@pytest.fixture(scope="module")
def feats(bank, rows: pd.DataFrame) -> dict[str, float]:
    for i in range(len(rows)):
        f = {n: float(rows[n].iloc[i]) for n in bank.inputs}
        if all(e.valid for e in bank.estimate(**f).values()):
            return f
    raise AssertionError("no row valid for every target")


def test_by_name_is_the_documented_form_and_unused_inputs_are_ignored(bank, feats) -> None:
    angle = bank["theta_total_deg"]
    assert "intensity_ratio" not in angle.inputs
    mine = {n: feats[n] for n in angle.reads}
    ref = angle.estimate(**mine)  # exactly what it reads: no intensity_ratio, no TypeError
    assert ref.valid
    for more in ({"intensity_ratio": 0.5}, {"photodiode_v": "junk", "unused": None}):
        assert angle.estimate(**mine, **more) == ref
    assert bank.estimate(**feats, photodiode_v=1.0) == bank.estimate(**feats)


def test_a_missing_input_is_invalid_with_its_name_and_never_raises(bank, feats) -> None:
    for t in TARGETS:
        est = bank[t]
        for name in est.reads:
            part = {n: v for n, v in feats.items() if n != name}
            for r in (est.estimate(**part), bank.estimate(**part)[t]):
                assert (r.valid, r.std) == (False, math.inf) and math.isnan(r.value)
                assert repr(name) in r.reason and r.reason.startswith("missing input")
            arr = est.estimate(**{n: np.full(4, v) for n, v in part.items()})
            assert arr.value.shape == (4,) and not arr.valid.any() and np.isinf(arr.std).all()


def test_positional_and_keyword_mix_ups_are_invalid_not_errors(bank, feats) -> None:
    est = bank["theta_pip_deg"]
    f, e = feats["flexor_mm"], feats["extensor_mm"]
    rest = {n: v for n, v in feats.items() if n not in ("flexor_mm", "extensor_mm")}
    rest.pop("intensity_ratio")
    # The thesis's positional order is kept; the angle model ignores the ratio.
    assert est.estimate(f, e, 0.7, **rest) == est.estimate(f, e, **rest)
    np.testing.assert_allclose(est.estimate(f, e, **rest)[:2], est.estimate(**feats)[:2])
    r = est.estimate(f, e, 0.7, 1.0, **rest)
    assert not r.valid and "at most 3" in r.reason and r.std == math.inf
    r = est.estimate(f, flexor_mm=f, **{n: v for n, v in rest.items()}, extensor_mm=e)
    assert not r.valid and r.reason == "input 'flexor_mm' given by position and by name"
    r = est.estimate(f, e, 0.7, intensity_ratio=0.7, **rest)
    assert r.reason == "input 'intensity_ratio' given by position and by name"
    out = bank.estimate(f, e, **rest)
    assert set(out) == set(TARGETS) and not any(x.valid for x in out.values())
    assert "by name" in out["force_n"].reason


@pytest.mark.parametrize(
    ("value", "kind"),
    [
        ("5", "str"),
        (b"3", "bytes"),
        (True, "bool"),
        (np.bool_(False), "bool"),
        (None, "NoneType"),
        (np.array(["5.0", "1"]), "str"),
        (np.array([True, False]), "bool"),
        (np.array([1.0, None], dtype=object), "object"),
    ],
)
def test_what_is_no_number_is_invalid_never_coerced(bank, feats, value, kind) -> None:
    for native in (rig.estimator.mlp.NATIVE, None):  # the compiled fast path and the numpy one
        saved, rig.estimator.mlp.NATIVE = rig.estimator.mlp.NATIVE, native
        try:
            fresh = load_all(
                Path(bank["force_n"].artifact.path).parents[1],
                session=bank["force_n"].artifact.meta.get("session_calibration", {}).get("session"),
            )
        finally:
            rig.estimator.mlp.NATIVE = saved
        for name in ("flexor_mm", "direction", "intensity_ratio"):
            out = fresh.estimate(**{**feats, name: value})
            for t, r in out.items():
                if name not in fresh[t].reads:
                    assert np.all(r.valid), (t, name)  # not read: ignored
                    continue
                assert not np.any(r.valid) and np.all(np.asarray(r.std) == math.inf), (t, r)
                assert np.ravel(r.reason)[0] == f"non-numeric input {name!r} ({kind})"
                alone = fresh[t].estimate(**{**feats, name: value})
                assert np.ravel(alone.reason)[0] == np.ravel(r.reason)[0]
    r = bank["force_n"].estimate(**feats, age_s=True)
    assert not r.valid and r.reason == "non-numeric input 'age_s' (bool)"


def test_masked_elements_are_invalid_the_others_estimated(bank, feats) -> None:
    est = bank["theta_mcp_deg"]
    arrays = {n: np.full(3, v) for n, v in feats.items()}
    plain = est.estimate(**arrays)
    masked = {**arrays, "flexor_mm": np.ma.array(arrays["flexor_mm"], mask=[False, True, False])}
    r = est.estimate(**masked)
    assert r.valid.tolist() == [True, False, True]
    assert r.reason[1] == "masked input flexor_mm" and r.std[1] == math.inf
    assert np.isnan(r.value[1])
    np.testing.assert_allclose(r.value[[0, 2]], plain.value[[0, 2]], rtol=1e-12)
    one = est.estimate(**{**feats, "direction": np.ma.masked})
    assert not one.valid and one.reason == "masked input direction" and one.std == math.inf
    assert bank.estimate(**masked)["theta_mcp_deg"].valid.tolist() == [True, False, True]


def test_the_label_range_is_recorded_and_an_estimate_beyond_it_is_invalid(models, rows) -> None:
    est = LiveEstimator.load(models / "theta_total_deg" / "v1")
    meta = json.loads((models / "theta_total_deg" / "v1" / "model.json").read_text())
    lo, hi = meta["output"]["train_min"], meta["output"]["train_max"]
    assert est.output_range == (lo, hi) and lo < hi
    assert lo >= float(rows["theta_total_deg"].min()) - 30 and hi <= 360
    # Travels far past the training range: the prior extrapolates the total past the labels.
    f = {n: float(rows[n].iloc[0]) for n in est.reads}
    f["flexor_mm"] = f["flexor_mm"] + 40.0
    f["extensor_mm"] = f["extensor_mm"] + 40.0
    r = est.estimate(**f)
    margin = est.range_margin_fraction * (hi - lo)
    assert r.value > hi + margin and math.isfinite(r.std) and not r.valid
    assert "out of training label range: theta_total_deg=" in r.reason
    arr = est.estimate(**{n: np.array([v, v]) for n, v in f.items()})
    assert not arr.valid.any() and "out of training label range" in arr.reason[0]
    np.testing.assert_allclose(arr.value, r.value, rtol=1e-12)


def _common_range(bank) -> tuple[np.ndarray, np.ndarray]:
    """Per input of the bank, the range inside every target's training range."""
    lo, hi = [], []
    for n in bank.inputs:
        arts = [(bank[t].artifact, bank[t].inputs.index(n)) for t in TARGETS if n in bank[t].inputs]
        lo.append(max(a.train_min[j] for a, j in arts))
        hi.append(min(a.train_max[j] for a, j in arts))
    return np.array(lo), np.array(hi)


def test_the_fast_path_hands_an_estimate_beyond_the_labels_to_the_general_path(models) -> None:
    """Inputs inside the training range whose estimate lies beyond the labels (a box corner):
    the fast path (compiled or numpy, one target or the bank) gives what the general path does."""
    for native in (rig.estimator.mlp.NATIVE, None):
        saved, rig.estimator.mlp.NATIVE = rig.estimator.mlp.NATIVE, native
        try:
            bank = load_all(models)
        finally:
            rig.estimator.mlp.NATIVE = saved
        rng = np.random.default_rng(3)
        lo, hi = _common_range(bank)
        seen = 0
        # The box's corners (where the travels disagree most), a few draws inside, and the
        # corners with both travels 40 mm past it: a model whose output margin (four times its
        # noise) covers every corner's estimate still extrapolates those past its labels.
        corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(len(lo), -1).T
        far = corners.copy()
        far[:, [bank.inputs.index("flexor_mm"), bank.inputs.index("extensor_mm")]] += 40.0
        for x in np.vstack([corners, rng.uniform(lo, hi, (40, len(lo))), far]):
            f = dict(zip(bank.inputs, map(float, x), strict=True))
            out = bank.estimate(**f)
            for t in TARGETS:
                general = bank[t]._general((), f, None)
                assert out[t].valid == general.valid and out[t].reason == general.reason
                assert bank[t].estimate(**f).reason == general.reason
                seen += "label range" in general.reason
        assert seen > 0  # the corners were reached
