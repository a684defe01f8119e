"""The twin's calibration record : which parameters of ``configs/rig/twin.yaml`` were
changed so the thesis's own recipe reproduces the thesis's RMSE, why, and the figures before/after.

The figures were measured with the thesis recipe exactly (``configs/model/thesis.yaml``) on the
default data set; ``make evaluate`` recomputes the "after" column on the current chain (its
``thesis_protocols`` section); "before" is the same with the old values passed as overrides.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

#: The twin's calibration to the thesis : what changed in configs/rig/twin.yaml and why.
#: (key, before, after, why)
CALIBRATION_CHANGES: tuple[tuple[str, str, str, str], ...] = (
    ("twin.friction.flexor_mu_wrap / extensor_mu_wrap", "0.15 / 0.12", "0.75 / 0.65",
     "within-session hysteresis: the thesis recipe's one-session RMSE was 0.67 deg (seed 1.17)"),
    ("twin.friction.jitter_frac", "0.2", "0.4", "sheath wear and seating differ per session"),
    ("twin.finger.geometry_jitter_frac", "0.02", "0.17",
     "session-to-session spread of the effective moment arms: the unseen-session RMSE was "
     "0.96 deg (seed 5.69); the largest single lever"),
    ("twin.finger.stiffness_jitter_frac", "0.05", "0.25", "hood stiffness per assembly"),
    ("twin.optics.bend_jitter_frac", "0 (new knob)", "0.15",
     "the fibre is re-seated per assembly, so light vs angle differs per session too"),
)  # fmt: skip

#: The thesis recipe (trainbr, 15 hidden, 3 inputs, camera labels, 1000 epochs) on the default
#: data set (twin-s1..s4, protocol=mixed), total-angle RMSE vs camera labels, deg: one session
#: 70/30 (mean of 4), the first three pooled 70/30, unseen session (mean of 4 LOSO folds).
#: Measured on processed rows built from the twin's devices (pipeline/testing.py).
CALIBRATION_FIGURES: dict[str, dict[str, float]] = {
    "thesis": {"one session": 1.17, "three sessions": 2.36, "unseen session": 5.69},
    "before": {"one session": 0.67, "three sessions": 0.79, "unseen session": 0.96},
    "after": {"one session": 0.97, "three sessions": 1.96, "unseen session": 5.45},
}


def calibration_section(out: Path) -> list[str]:
    """The calibration record for ``twin_report.md`` and ``calibration.png`` (before/after)."""
    keys = list(CALIBRATION_FIGURES["thesis"])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    x = np.arange(len(keys))
    for off, name in ((-0.27, "before"), (0.0, "thesis"), (0.27, "after")):
        ax.bar(x + off, [CALIBRATION_FIGURES[name][k] for k in keys], 0.27, label=name)
    ax.set_xticks(x, keys)
    ax.set(ylabel="thesis recipe RMSE vs labels (deg)", title="Twin calibration")
    ax.legend()
    fig.savefig(out / "calibration.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    lines = ["", "## Calibration to the thesis's RMSE", "",
             "| parameter | before | after | why |", "|---|---|---|---|"]  # fmt: skip
    lines += [f"| `{k}` | {b} | {a} | {why} |" for k, b, a, why in CALIBRATION_CHANGES]
    head = "| thesis recipe, total angle vs labels (deg) | thesis | before | after | ratio |"
    lines += ["", head, "|---|---|---|---|---|"]
    for k in keys:
        thesis, before, after = (CALIBRATION_FIGURES[n][k] for n in ("thesis", "before", "after"))
        ratio = after / thesis
        lines.append(f"| {k} | {thesis:.2f} | {before:.2f} | {after:.2f} | {ratio:.2f} |")
    note = "The current chain's figures: `reports/<run>/report.md`, thesis protocols."
    lines += ["", "![calibration](calibration.png)", "", note]
    return lines
