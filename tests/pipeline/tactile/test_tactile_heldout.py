"""The held-out fit of the phase classifier's thresholds: chosen on training cases only."""

from __future__ import annotations

import numpy as np

from pipeline.tactile.report.heldout import best_point, leave_one_out, objective
from rig.config import default_rig
from rig.grasp_model import StickSlipRecord


def _record(truth: list[int]) -> StickSlipRecord:
    t = np.arange(len(truth)) * 0.005
    n = len(truth)
    return StickSlipRecord(
        t_s=t, ratio=np.ones(n), truth=np.array(truth), deformation_mm=np.zeros(n)
    )


def _counts(right: float) -> np.ndarray:
    # Ten samples of each phase, ``right`` of them labelled and recalled correctly.
    return np.array([[right, 10.0, right, 10.0]] * 3)


def test_each_fold_is_fitted_on_its_training_cases_and_scored_on_the_rest() -> None:
    tac = default_rig().tactile
    assert tac is not None
    points = [tac.classifier, tac.classifier]
    truth = [0] * 10 + [1] * 10 + [2] * 10
    cases = [
        ("dragon_skin_10", "rod", 1.0, _record(truth)),
        ("dragon_skin_10", "flat", 2.0, _record(truth)),
        ("mold_star_20t", "rod", 2.0, _record(truth)),
    ]
    # Point 0 is perfect on the Dragon Skin cases and poor on Mold Star; point 1 the reverse,
    # but better on average over Dragon Skin + one Mold Star than point 0.
    counts = np.stack(
        [
            np.stack([_counts(10), _counts(10), _counts(2)]),
            np.stack([_counts(7), _counts(7), _counts(9)]),
        ]
    )
    labels = [[np.array(truth)] * 3] * 2
    assert objective(counts[0].sum(axis=0)) < objective(counts[1].sum(axis=0))
    assert best_point(counts, np.array([True, True, False])) == 0
    by = {h.scheme: h for h in leave_one_out(points, counts, labels, cases)}
    # Leaving Mold Star out, the fit sees only Dragon Skin and picks point 0, which then
    # scores 0.2 on the held-out Mold Star; leaving Dragon Skin out it picks point 1 (0.7).
    folds = {f["held_out"]: f for f in by["material"].folds}
    assert folds["mold_star_20t"]["held_out_scores"]["slip"]["recall"] == 0.2
    assert folds["dragon_skin_10"]["held_out_scores"]["slip"]["recall"] == 0.7
    # Pooled: every case held out exactly once.
    assert by["material"].pooled["stick"]["precision"] == (7 + 7 + 2) / 30
    assert int(by["indenter"].confusion.sum()) == 3 * len(truth)
    assert len(by["initial force"].folds) == 2
