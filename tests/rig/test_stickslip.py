"""Stick / pre-slip / slip on the tactile pad (ch. I 3, Figs. 6-7): the twin's test, the
real-time classifier on intensity alone, the derivative-threshold baseline and the scoring."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.tactile.report import load_test
from rig.config import TactileConfig, default_rig
from rig.controllers.grasp.stickslip import (
    PRE_SLIP,
    SLIP,
    STICK,
    DerivativeBaseline,
    PhaseClassifier,
    StickSlipRecord,
    classify,
    score_phases,
    simulate_stick_slip,
)


@pytest.fixture(scope="module")
def tac() -> TactileConfig:
    c = default_rig().tactile
    assert c is not None
    return c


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


def _slope_per_s(rec: StickSlipRecord, mask: np.ndarray) -> float:
    d = np.diff(rec.ratio) / np.diff(rec.t_s)
    return float(np.mean(d[mask[1:]]))


def _slip_onsets(truth: np.ndarray) -> np.ndarray:
    return np.flatnonzero((truth[1:] == SLIP) & (truth[:-1] != SLIP)) + 1


def test_every_case_goes_stick_pre_slip_slip_with_the_thesis_pattern(
    cases: dict[tuple[str, str, float], StickSlipRecord],
) -> None:
    for key, rec in cases.items():
        truth = rec.truth
        assert {STICK, PRE_SLIP, SLIP} <= set(truth.tolist()), key
        # Several stick-slip events per run, and each slip follows a pre-slip.
        onsets = _slip_onsets(truth)
        assert onsets.size >= 3, key
        assert all(truth[i - 1] == PRE_SLIP for i in onsets), key
        # The intensity pattern (Fig. 6b-d): it falls while stuck and is restored as it slips.
        # (The pad lags the truth by its 3 Hz time constant, 53 ms: 0.1 s after each slip.)
        lag = 20
        shifted = np.concatenate((np.zeros(lag, dtype=int), truth[:-lag]))
        assert _slope_per_s(rec, shifted == STICK) < -0.1, key
        ends = np.flatnonzero((truth[:-1] == SLIP) & (truth[1:] != SLIP)) + 1
        ends = ends[ends + lag < truth.size]
        for i in onsets[: ends.size]:
            j = ends[ends > i][0]
            assert rec.ratio[j + lag] - rec.ratio[i] > 5 * 0.002, (key, rec.t_s[i])  # 5 sigma


def test_the_materials_differ_in_slope_and_duration(
    cases: dict[tuple[str, str, float], StickSlipRecord],
) -> None:
    # ch. I 3: Mold Star 20T "has different slope and duration in terms of stick-slip phase".
    ds = cases[("dragon_skin_10", "rod", 1.0)]
    ms = cases[("mold_star_20t", "rod", 1.0)]

    def cycle_s(rec: StickSlipRecord) -> float:
        return float(np.median(np.diff(rec.t_s[_slip_onsets(rec.truth)])))

    # The stiffer ridge breaks away after half the travel: shorter cycles, smaller swings.
    assert cycle_s(ms) < 0.7 * cycle_s(ds)
    assert np.ptp(ms.ratio[ms.t_s > 2.0]) < 0.7 * np.ptp(ds.ratio[ds.t_s > 2.0])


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
    ph = ours["phases"]
    assert ph["slip"]["recall"] > 0.9 and ph["slip"]["precision"] > 0.8, ours
    assert ph["stick"]["recall"] > 0.9 and ph["stick"]["precision"] > 0.7, ours
    assert ph["pre_slip"]["precision"] > 0.9 and ph["pre_slip"]["recall"] > 0.3, ours
    # The baseline has no pre-slip at all, and misses slips the classifier finds.
    assert base["phases"]["pre_slip"]["recall"] == 0.0
    assert ph["slip"]["recall"] > base["phases"]["slip"]["recall"] + 0.2
    assert ours["slips_found"] > base["slips_found"]
    assert ours["latency_ms"] is not None and ours["latency_ms"] < 150.0
    assert ours["false_alarms_per_min"] < 1.0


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
