"""The finger's weight against the hood springs: how the twin's postures and tensions change.

For the weightless twin's springs without and with the weight, and for the springs the twin
ships (fitted with the weight on): on the nominal finger the weight's torque, the rest pose and
the postures against ``finger.coupling``'s spread; on twin sessions driven through a 0-120 deg
sweep the spread, the largest flexor tension against the thesis's 5 N and the light loss.
Writes ``reports/hood_springs/table.md`` and ``metrics.json``. See docs/design.md ("The
finger's weight").

    python studies/hood_springs.py [--sessions 24]
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np

from pipeline.files import write_study
from rig.config import RigConfig, load_rig_config, validate
from rig.kinematics import joint_angles_from_total, tendon_commands_from_total
from rig.schema import PositiveJointValues
from rig.twin import make_twin_rig, run_sweep
from rig.twin.finger import FingerStatics

ROOT = Path(__file__).resolve().parents[1]
#: The weightless twin's springs (DIP, PIP, MCP), N mm/rad: tuned before the weight was modelled.
WEIGHTLESS_SPRINGS = (10.0, 11.3, 13.8)
SPREAD_TOTALS_DEG = (20.0, 40.0, 60.0, 80.0, 100.0, 120.0)
SWEEP_DEG = np.arange(0.0, 121.0, 20.0)
PRETENSION_N = 1.25
QUIET = {
    ("optics", "led", "noise_enabled"): False,
    ("optics", "led", "drift_enabled"): False,
    ("contact", "noise_enabled"): False,
    ("motors", "noise_enabled"): False,
    ("clocks", "enabled"): False,
}


def _config(seed: int, springs: tuple[float, float, float], gravity: bool) -> RigConfig:
    cfg = copy.deepcopy(load_rig_config("twin"))
    cfg.seed = seed
    cfg.twin.finger.joint_stiffness_nmm_per_rad = PositiveJointValues(*springs)
    cfg.twin.finger.gravity_enabled = gravity
    for path, value in QUIET.items():
        node = cfg.twin
        for part in path[:-1]:
            node = getattr(node, part)
        setattr(node, path[-1], value)
    return validate(cfg, "rig")


def nominal(springs: tuple[float, float, float], gravity: bool) -> dict[str, object]:
    """The nominal finger's figures (no friction, no per-session draws)."""
    cfg = _config(0, springs, gravity)
    statics = FingerStatics(cfg.finger, np.asarray(springs), PRETENSION_N, 8, gravity=gravity)

    def settle(total: float) -> np.ndarray:
        _, xf, xe = tendon_commands_from_total(total, finger=cfg.finger)
        th = np.zeros(3)
        for _ in range(30):
            th = statics.solve(float(xf), float(xe), th).theta_rad
        return np.degrees(th)

    spread = [settle(t) - joint_angles_from_total(t, cfg.finger) for t in SPREAD_TOTALS_DEG]
    flexed = FingerStatics(cfg.finger, np.asarray(springs), PRETENSION_N, 8, gravity=True)
    return {
        "weight_on_straight_mcp_nmm": float(flexed.gravity_torque_nmm(np.zeros(3))[2]),
        "rest_deg": settle(0.0).round(2).tolist(),
        "at_60_deg": settle(60.0).round(2).tolist(),
        "at_120_deg": settle(120.0).round(2).tolist(),
        "spread_rms_deg": float(np.sqrt(np.mean(np.square(spread)))),
    }


def sessions(springs: tuple[float, float, float], gravity: bool, n: int) -> dict[str, float]:
    """The 0-120 deg sweep on ``n`` twin sessions (friction and per-session draws on)."""
    rms, flexor, loss = [], [], []
    for seed in range(n):
        rig = make_twin_rig(_config(seed, springs, gravity))
        for device in (rig.board, rig.stage, rig.motors):
            device.start()
        res = run_sweep(rig, SWEEP_DEG, dwell_s=0.3, control_hz=50, start=False)
        cmd = np.asarray(res.commanded_total_deg)
        ends = np.flatnonzero(np.r_[cmd[1:] != cmd[:-1], True])
        theta = np.stack([res.steps(f"theta_{j}_deg") for j in ("dip", "pip", "mcp")], axis=1)
        want = joint_angles_from_total(cmd[ends])
        rms.append(float(np.sqrt(np.mean((theta[ends] - want) ** 2))))
        flexor.append(float(res.steps("flexor_tension_n").max()))
        t = res.steps("transmission")
        loss.append(float(1.0 - t[ends[-1]] / t[ends[0]]))
    f_max = load_rig_config("twin").motor.max_tendon_force_n
    return {
        "sessions": n,
        "spread_rms_deg_mean": float(np.mean(rms)),
        "flexor_max_n": float(np.max(flexor)),
        "sessions_over_5_n": int(np.sum(np.asarray(flexor) > f_max)),
        "loss_at_120_deg_max": float(np.max(loss)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=24)
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "hood_springs")
    args = ap.parse_args(argv)
    if args.sessions < 1:
        print("error: --sessions: at least 1", file=sys.stderr)
        return 1
    shipped = load_rig_config("twin").twin.finger.joint_stiffness_nmm_per_rad.as_tuple()
    cases = [
        ("weightless twin's springs, no weight", WEIGHTLESS_SPRINGS, False),
        ("weightless twin's springs, weight on", WEIGHTLESS_SPRINGS, True),
        ("shipped springs, weight on", tuple(shipped), True),
    ]
    rows = []
    for label, springs, gravity in cases:
        rows.append(
            {
                "case": label,
                "springs_nmm_per_rad": list(springs),
                "gravity": gravity,
                "nominal": nominal(springs, gravity),
                "sessions": sessions(springs, gravity, args.sessions),
            }
        )
        print(f"{label}: done", flush=True)
    lines = [
        "# The finger's weight against the hood springs",
        "",
        f"Nominal finger: {PRETENSION_N} N pre-tension, no friction; postures DIP / PIP / MCP in "
        "deg at the protocols' tendon commands. Sessions: twin seeds 0.."
        f"{args.sessions - 1}, friction and per-session draws on, a 0-120 deg sweep.",
        "",
        "| case | springs DIP / PIP / MCP (N mm/rad) | rest (deg) | at 60 deg (deg) | "
        "at 120 deg (deg) | spread rms, nominal (deg) | spread rms, sessions mean (deg) | "
        "flexor max (N) | sessions over 5 N | loss at 120 deg, max (1) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        nom, ses = r["nominal"], r["sessions"]
        lines.append(
            f"| {r['case']} | {' / '.join(f'{v:g}' for v in r['springs_nmm_per_rad'])} | "
            f"{' / '.join(f'{v:.1f}' for v in nom['rest_deg'])} | "
            f"{' / '.join(f'{v:.1f}' for v in nom['at_60_deg'])} | "
            f"{' / '.join(f'{v:.1f}' for v in nom['at_120_deg'])} | {nom['spread_rms_deg']:.2f} | "
            f"{ses['spread_rms_deg_mean']:.2f} | {ses['flexor_max_n']:.2f} | "
            f"{ses['sessions_over_5_n']} of {ses['sessions']} | {ses['loss_at_120_deg_max']:.3f} |"
        )
    weight = rows[-1]["nominal"]["weight_on_straight_mcp_nmm"]
    lines += ["", f"The weight on the MCP of the straight finger: {weight:.2f} N mm.", ""]
    out: Path = args.out
    write_study(out, "\n".join(lines), rows)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
