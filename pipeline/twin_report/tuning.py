"""The twin's tuning to the thesis: which parameters of ``configs/rig/twin.yaml`` were changed so
the thesis's own recipe reproduces the thesis's RMSE, why, and the figures this run measures.

Every run measures them: the thesis recipe (``configs/model/thesis.yaml``) on four fresh twin
sessions (seeds 1-4, mixed protocol after the routine) on the thesis's three protocols,
total-angle RMSE against the camera labels. See docs/pipeline.md (the twin report).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from pipeline.evaluate import thesis_protocol_folds, thesis_recipe_config
from pipeline.evaluate.baselines import THESIS_FEATURES, ThesisRecipe
from pipeline.evaluate.report import THESIS_RMSE_DEG
from pipeline.folds import Fold, task_seed

#: The twin's tuning to the thesis: what changed in configs/rig/twin.yaml and why.
#: (key, earlier values, now, why): configuration values, not measurements.
TUNING_CHANGES: tuple[tuple[str, str, str, str], ...] = (
    ("twin.friction.flexor_mu_wrap / extensor_mu_wrap", "0.15 / 0.12 -> 0.75 / 0.65 -> 0.9 / 0.8",
     "1.1 / 1.0",
     "within-session hysteresis: the one-session RMSE was 0.67 deg at 0.15 (thesis 1.17), 0.85 "
     "at 0.75 once the weighted finger's stiffer hood springs came in, and 0.62 on make all's "
     "rendered sessions at 0.9"),
    ("twin.friction.slip_mm", "0.3", "0.5", "a wider friction loop with the friction above"),
    ("twin.friction.model", "dahl", "stick",
     "the Dahl ratio turned with the travel and raised the joint-side tension as the motor "
     "released, so a tight mounting closed further on release; inside the capstan band the "
     "tendon sticks (test_sheath_friction.py)"),
    ("twin.friction.jitter_frac", "0.2 -> 0.4", "0.5", "sheath wear and seating per session"),
    ("twin.finger.geometry_jitter_frac", "0.02 -> 0.17", "0.25",
     "session-to-session spread of the effective moment arms, the largest lever on the unseen "
     "session (0.96 deg at 0.02); at 0.32 one session's travels leave the others' range and the "
     "recipe's unseen figure runs away (9.5 deg, one fold 21)"),
    ("twin.finger.stiffness_jitter_frac", "0.05 -> 0.25", "0.30", "hood stiffness per assembly"),
    ("twin.optics.bend_jitter_frac", "0 -> 0.15", "0.35",
     "the fibre is re-seated per assembly; with the stretch loss on the strain (tiny on the "
     "150 mm tendons) the bend loss is nearly all of the light's session dependence, and 0.15 "
     "left the unseen session at 3.4 deg"),
)  # fmt: skip

#: The thesis's three protocols, in the order of :data:`THESIS_RMSE_DEG`'s keys.
PROTOCOLS: dict[str, str] = {
    "one_session": "one session, 70/30",
    "three_sessions": "three sessions pooled, 70/30",
    "unseen_session": "unseen session",
}
#: Sessions measured (the default data set's seeds) and the routine they start with.
SEEDS: tuple[int, ...] = (1, 2, 3, 4)
SESSION_OVERRIDES: tuple[str, ...] = ("protocol.calibrate=true",)
#: The twin is tuned when every figure lies within this ratio of the thesis's.
TOLERANCE = 0.30


@dataclass
class ThesisFigures:
    """The thesis recipe's RMSE (deg, against labels) per protocol, with its folds."""

    rmse_deg: dict[str, float]
    folds_deg: dict[str, dict[str, float]]

    def ratio(self, key: str) -> float:
        return self.rmse_deg[key] / THESIS_RMSE_DEG[key]

    def within(self, key: str) -> bool:
        return abs(self.ratio(key) - 1.0) <= TOLERANCE


def _session(seed: int, overrides: tuple[str, ...], label_sigma_deg: float | None) -> pd.DataFrame:
    from pipeline.dataset.twin import LABEL_SIGMA_DEG, twin_session

    sigma = LABEL_SIGMA_DEG if label_sigma_deg is None else label_sigma_deg
    return twin_session(
        seed, "mixed", overrides=[*SESSION_OVERRIDES, *overrides], label_sigma_deg=sigma
    )


def _fit_fold(df: pd.DataFrame, fold: Fold, model_cfg: dict, seed: int) -> float:
    """RMSE (deg) of the thesis recipe trained on ``fold.train``, against ``fold.test``'s labels."""
    ok = df["label_ok"].to_numpy(bool)
    train, test = fold.train[ok[fold.train]], fold.test[ok[fold.test]]
    x = df[list(THESIS_FEATURES)].to_numpy(np.float64)
    y = df["theta_total_deg"].to_numpy(np.float64)
    est = ThesisRecipe(model_cfg, task_seed(seed, "thesis", fold.name, "theta_total_deg"))
    mean, _ = est.fit(x[train], y[train]).predict(x[test])
    return float(np.sqrt(np.mean((mean - y[test]) ** 2)))


def unseen_folds(df: pd.DataFrame) -> list[Fold]:
    """Leave one session out: train on the others, test on it."""
    values = df["session"].to_numpy()
    return [
        Fold(f"unseen-{s}", np.flatnonzero(values != s), np.flatnonzero(values == s))
        for s in sorted(df["session"].unique())
    ]


def measure_thesis_recipe(
    overrides: tuple[str, ...] = (),
    seeds: tuple[int, ...] = SEEDS,
    n_jobs: int = 2,
    seed: int = 0,
    label_sigma_deg: float | None = None,
) -> ThesisFigures:
    """Drive ``seeds`` through the twin and score the thesis recipe on the three protocols.

    ``overrides`` are Hydra overrides of the sessions (``rig.twin...=``), e.g. an ablation;
    ``label_sigma_deg`` the camera labels' error per joint (default the label-error model's).
    """
    frames = Parallel(n_jobs=n_jobs)(
        delayed(_session)(s, overrides, label_sigma_deg) for s in seeds
    )
    df = pd.concat(frames, ignore_index=True)
    sessions = sorted(df["session"].unique())
    folds = thesis_protocol_folds(df, sessions, seed) + unseen_folds(df)
    model_cfg = thesis_recipe_config()
    rmse = Parallel(n_jobs=n_jobs)(delayed(_fit_fold)(df, f, model_cfg, seed) for f in folds)
    per: dict[str, dict[str, float]] = {k: {} for k in PROTOCOLS}
    for fold, value in zip(folds, rmse, strict=True):
        key = (
            "one_session"
            if fold.name.startswith("one-")
            else "three_sessions"
            if fold.name.startswith("three-")
            else "unseen_session"
        )
        per[key][fold.name] = value
    return ThesisFigures({k: float(np.mean(list(v.values()))) for k, v in per.items()}, per)


def tuning_section(out: Path, figures: ThesisFigures) -> list[str]:
    """The tuning record for ``twin_report.md`` and its plot ``tuning.png`` (this run's)."""
    keys = list(PROTOCOLS)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    x = np.arange(len(keys))
    ax.bar(x - 0.2, [THESIS_RMSE_DEG[k] for k in keys], 0.4, label="thesis")
    ax.bar(x + 0.2, [figures.rmse_deg[k] for k in keys], 0.4, label="twin, this run")
    for k, xi in zip(keys, x, strict=True):
        lo, hi = ((1 - s * TOLERANCE) * THESIS_RMSE_DEG[k] for s in (1, -1))
        ax.plot([xi + 0.02, xi + 0.38], [lo, lo], "k:", lw=0.8)
        ax.plot([xi + 0.02, xi + 0.38], [hi, hi], "k:", lw=0.8)
    ax.set_xticks(x, [PROTOCOLS[k] for k in keys], fontsize=8)
    ax.set(ylabel="thesis recipe RMSE vs labels (deg)", title="Twin tuning (dotted: +-30 %)")
    ax.legend()
    fig.savefig(out / "tuning.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    lines = ["", "## Tuning to the thesis's RMSE", "",
             "| parameter | earlier | now | why |", "|---|---|---|---|"]  # fmt: skip
    lines += [f"| `{k}` | {b} | {a} | {why} |" for k, b, a, why in TUNING_CHANGES]
    lines += [
        "",
        f"The thesis recipe (`configs/model/thesis.yaml`) on twin sessions {SEEDS[0]}-{SEEDS[-1]}"
        " measured by this run (mixed protocol after the routine, rows from the twin's devices, "
        "camera-label error model), total-angle RMSE against the labels:",
        "",
        "| protocol | thesis (deg) | twin (deg) | ratio | within +-30 %? | folds (deg) |",
        "|---|---|---|---|---|---|",
    ]
    for k in keys:
        folds = ", ".join(f"{v:.2f}" for v in figures.folds_deg[k].values())
        lines.append(
            f"| {PROTOCOLS[k]} | {THESIS_RMSE_DEG[k]:.2f} | {figures.rmse_deg[k]:.2f} | "
            f"{figures.ratio(k):.2f} | {'yes' if figures.within(k) else 'NO'} | {folds} |"
        )
    lines += ["", "![tuning](tuning.png)"]
    return lines
