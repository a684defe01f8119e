"""Fig. 8's level on the twin's pad: what moves it, and what holding it within 0.1 V costs.

Two things darken the pad as the bottle fills, whatever the controller: the bristles' static
deflection carries the weight (``z = m g / (2 sigma0)``, eq. 1's tilt), and the grip that holds
it presses harder (``1 - slope * N``), both set by assumed values. Every grasp run and the
robustness grid again with ``sigma0`` (both jaws) and the slope changed; the compensation's fall
split on the pad's static model; ``reports/fig8_level/``. See docs/controllers.md.

    python studies/fig8_level.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import compose, validate_config
from pipeline.files import write_study
from pipeline.grasp_report import THESIS_FIG8_LEVEL_V, rows_from_runs
from pipeline.grasp_report.robustness import robust_counts, run_robustness
from pipeline.grasp_report.runs import run_all
from rig.grasp_model import GRAVITY_M_S2
from rig.twin.tactile import TactileSensor

ROOT = Path(__file__).resolve().parents[1]
#: (LuGre sigma0 N/m, Dragon Skin 10's force slope 1/N): the shipped pair first.
VARIANTS = (
    (3000.0, 0.04),
    (6000.0, 0.04),
    (8000.0, 0.04),
    (10000.0, 0.04),
    (12000.0, 0.04),
    (20000.0, 0.04),
    (8000.0, 0.02),
    (10000.0, 0.02),
)


def level_parts(runs: Any, rig: Any) -> dict[str, float]:
    """The compensation's level fall split on the pad's static model (V): the bristles'
    deflection at the first grip, then the grip's rise; and the least grip rise that holds the
    fill (``(m1 - m0) g / (2 mu_static)``) priced at the pad's slope."""
    tac = rig.tactile
    pad = TactileSensor(tac, np.random.default_rng(0))
    run = runs["bottle"]["slip"]
    tr = run.traces
    ok = np.isfinite(tr["feedback_ratio"])
    z, n, m = tr["pad_deformation_mm"][ok], tr["grip_force_n"][ok], tr["mass_kg"][ok]
    v = tac.volts_per_ratio
    start, end = pad.static_ratio(n[0], z[0]), pad.static_ratio(n[-1], z[-1])
    tilt_only = pad.static_ratio(n[0], z[-1])
    least_rise_n = (m[-1] - m[0]) * GRAVITY_M_S2 / (2.0 * tac.contact.mu_static)
    least = pad.static_ratio(n[0], z[-1]) - pad.static_ratio(n[0] + least_rise_n, z[-1])
    return {
        "mass_start_g": float(m[0] * 1e3),
        "mass_end_g": float(m[-1] * 1e3),
        "deflection_start_mm": float(z[0]),
        "deflection_end_mm": float(z[-1]),
        "grip_start_n": float(n[0]),
        "grip_end_n": float(n[-1]),
        "static_fall_v": float((start - end) * v),
        "deflection_part_v": float((start - tilt_only) * v),
        "grip_part_v": float((tilt_only - end) * v),
        "least_grip_rise_n": float(least_rise_n),
        "least_grip_part_v": float(least * v),
    }


def variant(sigma0: float, slope: float) -> dict[str, Any]:
    """Every grasp run and the robustness grid on the twin with ``sigma0`` and ``slope``."""
    typed = validate_config(
        compose(
            [
                f"rig.tactile.contact.sigma0_n_per_m={sigma0}",
                # The other jaw's pad is taken as silicone like the sensor's: stiffened alike.
                f"rig.gripper.finger_contact.sigma0_n_per_m={sigma0}",
                f"rig.tactile.materials.dragon_skin_10.force_slope_per_n={slope}",
            ]
        )
    )
    runs = run_all(typed.rig, typed.rig.seed, typed.controller)
    study = run_robustness(typed.rig, typed.rig.seed, chosen=typed.controller)
    rows = rows_from_runs(runs, study)
    slip = runs["bottle"]["slip"].metrics
    return {
        "sigma0_n_per_m": sigma0,
        "force_slope_per_n": slope,
        "level_range_v": slip["feedback_level_range_v"],
        "compensation_holds": not slip["dropped"],
        "mrac_level_range_v": runs["bottle"]["mrac"].metrics["feedback_level_range_v"],
        **level_parts(runs, typed.rig),
        "robust": robust_counts(study),
        "claims_met": sum(r.ok for r in rows),
        "claims": len(rows),
        "missed": [r.figure for r in rows if not r.ok],
    }


def table(rows: list[dict[str, Any]]) -> list[str]:
    """The study's page."""
    lines = [
        "# Fig. 8's level on the twin's pad",
        "",
        "`make study-fig8`: every grasp run and the robustness grid with the LuGre stiffness "
        "`sigma0` and the pad's force slope changed (the first row is the shipped twin). The "
        "compensation's level is the range of its 6 Hz averaged intensity after the first impact "
        f"(Fig. 8a: within {THESIS_FIG8_LEVEL_V:g} V); its fall on the pad's static model is split "
        "into the bristles' deflection (the load, whatever the grip) and the grip's rise; the "
        "least rise is the grip that only just holds the fill, at the pad's slope. Robust: "
        "objects held with the slip rate within +-0.2 mm/s, of nine (ch. II 5).",
        "",
        "| sigma0 (N/m) | slope (1/N) | level (V) | deflection part (V) | grip part (V) | "
        "least grip part (V) | deflection (mm) | grip (N) | compensation holds the bottle | "
        "MRAC robust | compensation robust | claims met | missed |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        missed = "; ".join(r["missed"]) or "none"
        lines.append(
            f"| {r['sigma0_n_per_m']:.0f} | {r['force_slope_per_n']:.2f} "
            f"| {r['level_range_v']:.3f} | {r['deflection_part_v']:.3f} "
            f"| {r['grip_part_v']:.3f} | {r['least_grip_part_v']:.3f} "
            f"| {r['deflection_start_mm']:.2f} -> {r['deflection_end_mm']:.2f} "
            f"| {r['grip_start_n']:.2f} -> {r['grip_end_n']:.2f} "
            f"| {'yes' if r['compensation_holds'] else 'no (dropped)'} "
            f"| {r['robust']['mrac']} | {r['robust']['slip']} "
            f"| {r['claims_met']} of {r['claims']} | {missed} |"
        )
    level_ok = [r for r in rows if r["level_range_v"] <= THESIS_FIG8_LEVEL_V]
    held = [r for r in level_ok if r["compensation_holds"]]
    every = [r for r in rows if not r["missed"]]
    lines += [
        "",
        f"- The level is within {THESIS_FIG8_LEVEL_V:g} V in {len(level_ok)} of {len(rows)} "
        f"variants, and in {len(held)} of them slip compensation holds the bottle; every claim "
        f"of the grasp report is met in {len(every)}.",
    ]
    held_all = [r for r in rows if r["compensation_holds"]]
    if held_all:
        best = min(held_all, key=lambda r: r["level_range_v"])
        lines.append(
            f"- Where the compensation holds, its level is at least {best['level_range_v']:.3f} V "
            f"(sigma0 {best['sigma0_n_per_m']:.0f} N/m, slope {best['force_slope_per_n']:.2f}/N): "
            f"{best['deflection_part_v']:.3f} V of it the fill's deflection and "
            f"{best['grip_part_v']:.3f} V the grip it closed by."
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "fig8_level")
    args = ap.parse_args(argv)
    rows = []
    for sigma0, slope in VARIANTS:
        rows.append(variant(sigma0, slope))
        r = rows[-1]
        print(
            f"sigma0 {sigma0:.0f} N/m, slope {slope:.2f}/N: level {r['level_range_v']:.3f} V, "
            f"claims met {r['claims_met']} of {r['claims']}",
            flush=True,
        )
    lines = table(rows)
    out = args.out
    write_study(out, "\n".join(lines), rows)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
