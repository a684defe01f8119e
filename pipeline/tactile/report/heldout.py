"""The phase classifier's thresholds fitted on training cases and scored on held-out ones.

Used by :mod:`pipeline.tactile.report`. Every point of the threshold grid
(``tactile.stickslip.threshold_grid``) labels every case once
(:func:`rig.controllers.grasp.stickslip.label_phases`); the scores of any set of cases are
sums of per-case counts, so each fold's fit is a sum and an argmax. Three schemes leave one
value out at a time: a material, an indenter, an initial normal force. A fold's thresholds are
the grid point whose *training* cases score best (the smallest of the six precisions and
recalls, then their mean); they are then scored on the held-out cases only. Each case is held
out once per scheme, so the pooled held-out counts cover every case.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.config import PhaseClassifierConfig, TactileConfig
from rig.controllers.grasp.stickslip import label_phases, phase_counts, precision_recall
from rig.grasp_model import PHASES, StickSlipRecord

#: The three leave-one-out schemes: which part of a case's key is held out.
SCHEMES = {"material": 0, "indenter": 1, "initial force": 2}
Case = tuple[str, str, float, StickSlipRecord]


def grid_points(
    grid: dict[str, list[float]], base: PhaseClassifierConfig
) -> list[PhaseClassifierConfig]:
    """Every combination of the grid's values, the other thresholds from ``base``."""
    keys = sorted(grid)
    return [
        dataclasses.replace(base, **dict(zip(keys, values, strict=True)))
        for values in itertools.product(*(grid[k] for k in keys))
    ]


def objective(counts: np.ndarray) -> tuple[float, float]:
    """The worst of the six precisions and recalls, then their mean (higher is better)."""
    pr = precision_recall(counts)
    values = [v for p in PHASES for v in pr[p].values()]
    return min(values), float(np.mean(values))


@dataclass
class HeldOut:
    """One scheme's folds: held-out value, fitted thresholds, held-out scores; and the pool."""

    scheme: str
    folds: list[dict[str, Any]]
    pooled: dict[str, dict[str, float]]
    confusion: np.ndarray  # truth x prediction, samples, pooled over the held-out cases


def evaluate(
    tac: TactileConfig, cases: list[Case], grid: dict[str, list[float]], tolerance_s: float
) -> tuple[list[PhaseClassifierConfig], np.ndarray, list[list[np.ndarray]]]:
    """``(grid points, counts[point, case, phase, 4], labels of every point and case)``."""
    points = grid_points(grid, tac.classifier)
    counts = np.zeros((len(points), len(cases), len(PHASES), 4))
    labels: list[list[np.ndarray]] = []
    for i, c in enumerate(points):
        row = []
        for j, (material, _, _, rec) in enumerate(cases):
            pad = tac.with_material(material)
            lab, _ = label_phases(rec.ratio, pad.rate_hz, c)
            counts[i, j] = phase_counts(rec, lab, tolerance_s)
            row.append(lab)
        labels.append(row)
    return points, counts, labels


def best_point(counts: np.ndarray, mask: np.ndarray) -> int:
    """The grid point whose cases under ``mask`` score best (:func:`objective`)."""
    scores = [objective(counts[i, mask].sum(axis=0)) for i in range(counts.shape[0])]
    return max(range(len(scores)), key=lambda i: scores[i])


def leave_one_out(
    points: list[PhaseClassifierConfig],
    counts: np.ndarray,
    labels: list[list[np.ndarray]],
    cases: list[Case],
) -> list[HeldOut]:
    """Every scheme of :data:`SCHEMES`, fitted on the rest, scored on the one left out."""
    out = []
    for scheme, part in SCHEMES.items():
        keys = [c[part] for c in cases]
        folds, pooled = [], np.zeros((len(PHASES), 4))
        confusion = np.zeros((len(PHASES), len(PHASES)), dtype=int)
        for value in dict.fromkeys(keys):
            test = np.array([k == value for k in keys])
            i = best_point(counts, ~test)
            held = counts[i, test].sum(axis=0)
            pooled += held
            for j in np.flatnonzero(test):
                truth, pred = cases[j][3].truth, np.asarray(labels[i][j], dtype=int)
                np.add.at(confusion, (truth, pred), 1)
            folds.append(
                {
                    "held_out": value,
                    "thresholds": dataclasses.asdict(points[i]),
                    "train": precision_recall(counts[i, ~test].sum(axis=0)),
                    "held_out_scores": precision_recall(held),
                }
            )
        out.append(HeldOut(scheme, folds, precision_recall(pooled), confusion))
    return out


def feature_overlap(
    tac: TactileConfig, cases: list[Case], thresholds: PhaseClassifierConfig
) -> dict[str, Any]:
    """The classifier's feature (slope over the stick rate) by true phase: its quantiles, and
    for each pair the share of one phase's samples inside the other's 10-90 % range."""
    by_phase: dict[str, list[np.ndarray]] = {p: [] for p in PHASES}
    for material, _, _, rec in cases:
        _, feat = label_phases(rec.ratio, tac.with_material(material).rate_hz, thresholds)
        for code, name in enumerate(PHASES):
            f = feat[rec.truth == code]
            by_phase[name].append(f[np.isfinite(f)])
    values = {p: np.concatenate(v) if v else np.zeros(0) for p, v in by_phase.items()}
    qs = (5, 25, 50, 75, 95)
    quantiles = {
        p: dict(zip(map(str, qs), np.percentile(v, qs).tolist(), strict=True)) if v.size else {}
        for p, v in values.items()
    }
    inside: dict[str, dict[str, float]] = {}
    for a in PHASES:
        inside[a] = {}
        for b in PHASES:
            if a == b or not values[a].size or not values[b].size:
                continue
            lo, hi = np.percentile(values[b], (10, 90))
            inside[a][b] = float(np.mean((values[a] >= lo) & (values[a] <= hi)))
    return {"quantiles": quantiles, "inside": inside, "values": values}
