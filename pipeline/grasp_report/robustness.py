"""The grasp report's robustness study: MRAC and slip compensation (and two ablations of it)
on objects of other friction and weight, judged by the thesis's criterion (ch. II 1, 5).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from pipeline.config import ControllerConfig
from pipeline.grasp_report.runs import config_for
from rig.config import RigConfig
from rig.controllers.grasp.anti_slip import SLIP_RATE_BAND_MM_S, run_closed_loop
from rig.twin.grasp import BottleWorld

#: The thesis's band for the slip rate under MRAC after the first impact (ch. II 4.2), mm/s.
THESIS_RATE_BAND_MM_S = SLIP_RATE_BAND_MM_S
#: The thesis's robustness (ch. II 1: "different objects have different weights, textures";
#: ch. II 5: MRAC "more robust than the others, as the weight keeps being added, since the
#: velocity stays near zero"): objects the controllers are not told about. Both pads'
#: friction scaled (another texture; 1.0 is Table 3's mu = 1.5) and the pour's final mass
#: (another weight; the same 20 s pour, so a faster fill). 0.8 keeps the initial grasp holding
#: the empty bottle through the first impact; 0.8 kg keeps the grip MRAC needs inside the
#: 5 N squeeze window (a study choice).
ROBUST_MU_SCALES = (0.8, 1.0, 1.2)
ROBUST_FINAL_MASSES_KG = (0.5, 0.65, 0.8)
#: The controllers of the study: the two the thesis compares, and the compensation without its
#: classifier gate and at twice its gain (ablations: what the MRAC's adaptation stands in for).
ROBUST_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "mrac": ("mrac", {}),
    "slip": ("slip", {}),
    "slip, ungated": ("slip", {"gate_on_phase": False}),
    "slip, ungated, gain 2": ("slip", {"gate_on_phase": False, "gain": 2.0}),
}


@dataclass(frozen=True)
class RobustCase:
    """One object of the robustness study: friction scale of both pads, final mass."""

    mu_scale: float
    mass_final_kg: float


#: Study results: ``{case: {variant: the run's metrics}}``.
Robustness = dict[RobustCase, dict[str, dict[str, float]]]


def with_friction(rig_cfg: RigConfig, scale: float) -> RigConfig:
    """``rig_cfg`` with both pads' static and sliding friction times ``scale``."""
    tac, grip = rig_cfg.tactile, rig_cfg.gripper
    assert tac is not None and grip is not None

    def _scaled(c: Any) -> Any:
        return dataclasses.replace(
            c, mu_static=c.mu_static * scale, mu_coulomb=c.mu_coulomb * scale
        )

    return dataclasses.replace(
        rig_cfg,
        tactile=dataclasses.replace(tac, contact=_scaled(tac.contact)),
        gripper=dataclasses.replace(grip, finger_contact=_scaled(grip.finger_contact)),
    )


def run_robustness(
    rig_cfg: RigConfig,
    seed: int,
    cases: list[RobustCase] | None = None,
    variants: tuple[str, ...] | None = None,
    chosen: ControllerConfig | None = None,
) -> Robustness:
    """Every variant of :data:`ROBUST_VARIANTS` on every case (default: the full grid)."""
    if cases is None:
        cases = [RobustCase(m, k) for m in ROBUST_MU_SCALES for k in ROBUST_FINAL_MASSES_KG]
    out: Robustness = {}
    for case in cases:
        rig = with_friction(rig_cfg, case.mu_scale)
        out[case] = {}
        for variant in variants or tuple(ROBUST_VARIANTS):
            controller, slip_changes = ROBUST_VARIANTS[variant]
            params = copy.deepcopy(config_for("bottle", controller, chosen)[1])
            params["bottle"]["mass_final_kg"] = case.mass_final_kg
            if slip_changes:
                params["slip"].update(slip_changes)
            out[case][variant] = run_closed_loop(
                params, rig, seed, make_world=BottleWorld.for_rig
            ).metrics
    return out


def robust_ok(m: dict[str, float]) -> bool:
    """The thesis's criterion on one run: held, and the slip rate within the Fig. 17 band
    after the first impact."""
    return not m["dropped"] and m["max_abs_slip_rate_after_impact_mm_s"] <= THESIS_RATE_BAND_MM_S


def robust_counts(study: Robustness) -> dict[str, int]:
    """Cases each variant passes :func:`robust_ok` on."""
    variants = {v for by in study.values() for v in by}
    return {v: sum(robust_ok(by[v]) for by in study.values() if v in by) for v in variants}


def robustness_table(study: Robustness) -> list[dict[str, Any]]:
    """``robustness.json``: one row per case and variant, NaN as ``None``."""
    keys = (
        "dropped",
        "drop_time_s",
        "slip_mm",
        "max_abs_slip_rate_after_impact_mm_s",
        "slip_rate_in_band_share",
        "max_grip_force_n",
    )

    def _num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    return [
        {
            "mu_scale": case.mu_scale,
            "mass_final_kg": case.mass_final_kg,
            "variant": variant,
            "ok": robust_ok(m),
            **{k: _num(m[k]) for k in keys},
        }
        for case, by in study.items()
        for variant, m in by.items()
    ]


def robustness_lines(study: Robustness, chosen: ControllerConfig | None = None) -> list[str]:
    """The robustness study's section of ``grasp_report.md``."""
    bottle = config_for("bottle", "mrac", chosen)[1]["bottle"]
    counts = robust_counts(study)
    n = len(study)
    lines = [
        "## Robustness: objects the controllers are not told about (ch. II 1, 5)",
        "",
        f"Both pads' friction scaled (mu_s = 1.5 x scale) and the pour's final mass (same "
        f"20 s pour), {n} objects; every controller keeps its shipped settings. Criterion (the "
        f"thesis's): held, and the true slip rate within +-{THESIS_RATE_BAND_MM_S} mm/s after the "
        "first impact (Fig. 17's band). Figures: `robustness.json`.",
        "",
        "| controller | objects passed | of |",
        "|---|---|---|",
        *(f"| {v} | {counts[v]} | {n} |" for v in ROBUST_VARIANTS if v in counts),
        "",
        "| mu_s | final mass g | fill g/s | controller | held | max slip rate mm/s | "
        "in band % | slip mm | max grip N |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    max_grip = {
        v: max((by[v]["max_grip_force_n"] for by in study.values() if v in by), default=math.nan)
        for v in ("mrac", "slip")
    }
    for case, by in study.items():
        fill = 1e3 * (case.mass_final_kg - bottle["mass0_kg"]) / bottle["pour_duration_s"]
        for variant, m in by.items():
            rate = m["max_abs_slip_rate_after_impact_mm_s"]
            share = m["slip_rate_in_band_share"]
            lines.append(
                f"| {1.5 * case.mu_scale:.2f} | {case.mass_final_kg * 1e3:.0f} | {fill:.1f} | "
                f"{variant} | {'no' if m['dropped'] else 'yes'} | "
                f"{rate:.3f} | {100 * share:.0f} | {m['slip_mm']:.2f} | "
                f"{m['max_grip_force_n']:.2f} |"
            )
    lines += [
        "",
        "What produces the difference: MRAC's `Theta_hat' = -gamma_3 e` integrates the sensed "
        "creep (with `b_m = a_m`, `e` is the slip rate seen through a `1/abs(a_m)` lag), and "
        "`k_x`, `k_I` grow with it, so the grip it adds per mm of creep is learnt from the "
        "object: a heavier, faster fill or a slicker surface keeps the pad creeping, and the "
        "gains keep adapting until it stops. The compensation closes a fixed 1 mm per mm of "
        "pad deformation, and only once the classifier reports pre-slip or slip: right for the "
        "object it was set for, late and too little for one that needs more. The ablations "
        "(the compensation ungated, and at twice its gain) measure how much of that each "
        "fixed choice costs.",
        "",
        f"Where MRAC loses: it grips harder (up to {max_grip['mrac']:.2f} N against the "
        f"compensation's {max_grip['slip']:.2f} N; the squeeze window's clamp is "
        "5 N), and a compensation retuned for these objects passes "
        f"{counts.get('slip, ungated, gain 2', 0)} of {n}: MRAC's edge is reaching that "
        "without being tuned to the object, not a grip no fixed law can reach.",
    ]
    return lines
