"""Stick / pre-slip / slip on the tactile pad (ch. I 3, Figs. 6-7): the twin's test, the
real-time classifier on intensity alone, the derivative-threshold baseline and the scoring."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.tactile.report import load_test
from rig.config import TactileConfig
from rig.controllers.grasp.stickslip import (
    DerivativeBaseline,
    PhaseClassifier,
    classify,
    label_phases,
    score_phases,
)
from rig.grasp_model import PRE_SLIP, SLIP, STICK, StickSlipRecord
from rig.twin.stickslip import simulate_stick_slip


@pytest.fixture(scope="module")
def cases(tac: TactileConfig) -> dict[tuple[str, str, float], StickSlipRecord]:
    """A corner of Figs. 6b-d: both materials, two indenters, two initial forces (~1 s)."""
    test, grid = load_test()
    out = {}
    for i, (m, ind, f) in enumerate(
        [
            ("dragon_skin_10", "rod", 1.0),
            ("dragon_skin_10", "flat", 3.0),
            ("mold_star_20t", "rod", 1.0),
            ("mold_star_20t", "round", 3.0),
        ]
    ):
        mu = grid["indenters"][ind]
        out[(m, ind, f)] = simulate_stick_slip(
            tac.with_material(m), test, mu["mu_static"], mu["mu_coulomb"], f, seed=i
        )
    return out


def _slip_onsets(truth: np.ndarray) -> np.ndarray:
    return np.flatnonzero((truth[1:] == SLIP) & (truth[:-1] != SLIP)) + 1


def test_every_case_breaks_away_once_and_the_normal_force_goes_to_0(
    cases: dict[tuple[str, str, float], StickSlipRecord],
) -> None:
    # Fig. 6a: stuck from loading to the largest displacement without slip (steps 1-4), then
    # one slip in which the measured normal force decreases to 0 (steps 4-6).
    for (material, indenter, f0), rec in cases.items():
        key = (material, indenter, f0)
        assert {STICK, PRE_SLIP, SLIP} <= set(rec.truth.tolist()), key
        onsets = _slip_onsets(rec.truth)
        assert onsets.size == 1, (key, rec.t_s[onsets])
        i = onsets[0]
        assert rec.truth[i - 1] == PRE_SLIP, key  # the pre-slip comes first
        f_n = rec.normal_force_n
        assert f_n is not None
        # The press holds while stuck (the bending ridge's tip sinks a little: below F0).
        assert 0.7 * f0 < f_n[:i].min() and f_n[:i].max() == pytest.approx(f0)
        assert f_n[i:].min() == 0.0 and f_n[-1] == 0.0
        # The intensity falls while stuck (seen 0.1 s late: the 3 Hz pad) and is restored once
        # nothing touches the pad.
        assert rec.ratio[: i + 20].min() < rec.ratio[0] - 0.04, key
        assert rec.ratio[-1] > 0.9, key


def test_the_materials_differ_in_slope_and_duration(
    cases: dict[tuple[str, str, float], StickSlipRecord],
) -> None:
    # ch. I 3: Mold Star 20T "has different slope and duration in terms of stick-slip phase".
    ds = cases[("dragon_skin_10", "rod", 1.0)]
    ms = cases[("mold_star_20t", "rod", 1.0)]

    def breakaway_s(rec: StickSlipRecord) -> float:
        return float(rec.t_s[_slip_onsets(rec.truth)[0]])

    # The stiffer ridge breaks away after less travel, with a smaller swing of the light.
    assert breakaway_s(ms) < 0.9 * breakaway_s(ds)
    assert np.ptp(ms.ratio) < 0.7 * np.ptp(ds.ratio)


def test_the_classifier_beats_the_derivative_threshold(
    tac: TactileConfig, cases: dict[tuple[str, str, float], StickSlipRecord]
) -> None:
    recs = list(cases.values())
    pads = [tac.with_material(k[0]) for k in cases]
    ours = score_phases(
        recs, [classify(r, PhaseClassifier(p)) for r, p in zip(recs, pads, strict=True)], 0.3, 0.1
    )
    base = score_phases(
        recs,
        [classify(r, DerivativeBaseline(p)) for r, p in zip(recs, pads, strict=True)],
        0.3,
        0.1,
    )
    ph, bph = ours["phases"], base["phases"]
    # The rig's thresholds (set for the bottle loop) find pre-slip and more of the slip.
    assert ph["pre_slip"]["precision"] > 0.9 and ph["pre_slip"]["recall"] > 0.5, ours
    assert bph["pre_slip"]["recall"] == 0.0
    assert ph["slip"]["recall"] > bph["slip"]["recall"] + 0.3
    assert ph["stick"]["precision"] > bph["stick"]["precision"]
    assert ours["slips_found"] > base["slips_found"]
    assert ours["latency_ms"] is not None and ours["latency_ms"] < base["latency_ms"]
    assert ours["false_alarms_per_min"] < 1.0


def test_the_whole_record_labels_are_the_live_classifier_s(
    tac: TactileConfig, cases: dict[tuple[str, str, float], StickSlipRecord]
) -> None:
    thresholds = dataclasses.replace(tac.classifier, slip_rise_fraction=0.05, floor_per_s=0.02)
    for (material, _, _), rec in cases.items():
        pad = tac.with_material(material)
        fast, feature = label_phases(rec.ratio, pad.rate_hz, thresholds)
        live = classify(rec, PhaseClassifier(pad, thresholds=thresholds))
        np.testing.assert_array_equal(fast, live)
        # The feature: slope over the stick rate, negative while the light falls.
        assert (
            np.nanmedian(feature[rec.truth == STICK]) < 0 < np.nanmedian(feature[rec.truth == SLIP])
        )


def test_the_classifier_reads_intensity_only_and_holds_still_on_a_quiet_pad(
    tac: TactileConfig,
) -> None:
    # Its one input is the intensity sample; on an untouched, noisy pad it never calls a slip.
    clf = PhaseClassifier(tac)
    rng = np.random.default_rng(3)
    labels = [clf.update(0.9 + tac.noise_std * float(rng.standard_normal())) for _ in range(12000)]
    assert SLIP not in labels and PRE_SLIP not in labels


def test_scoring_on_a_hand_made_record() -> None:
    t = np.arange(10) * 0.1
    truth = np.array([0, 0, 0, 1, 1, 2, 2, 0, 0, 0])
    rec = StickSlipRecord(t_s=t, ratio=np.ones(10), truth=truth, deformation_mm=np.zeros(10))
    # One sample late on the slip, and a spurious slip at the end.
    pred = np.array([0, 0, 0, 1, 1, 1, 2, 2, 0, 2])
    s = score_phases([rec], [pred], match_window_s=0.15, label_tolerance_s=0.0)
    assert s["phases"]["slip"]["precision"] == pytest.approx(1 / 3)
    assert s["phases"]["slip"]["recall"] == pytest.approx(1 / 2)
    assert s["phases"]["pre_slip"]["recall"] == 1.0
    assert s["latency_ms"] == pytest.approx(100.0)
    # The slip at 0.9 s starts 0.3 s after the last true slip sample: one false alarm in 0.9 s.
    assert s["false_alarms_per_min"] == pytest.approx(1 / (0.9 / 60.0))
    # With one sample of tolerance, the late slip label counts.
    s = score_phases([rec], [pred], match_window_s=0.15, label_tolerance_s=0.1)
    assert s["phases"]["slip"]["precision"] == pytest.approx(2 / 3)
