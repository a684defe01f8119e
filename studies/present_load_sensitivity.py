"""How much the shipped models lean on the present load: fresh twin sessions whose XL430 load
reading is worse than the twin's default (more read noise, a larger current-sense zero, a
wider gear-friction band), scored uncalibrated and after the routine.

Each row: one setting of ``rig.twin.motors.present_load``, the same seeds and protocols, RMSE
against truth per target in the three modes. Writes ``reports/present_load/table.md``. See
docs/session_calibration.md ("Validity on a new mounting").

    python studies/present_load_sensitivity.py      # after make all
"""

from __future__ import annotations

import argparse
from pathlib import Path

import new_session

from pipeline.files import write_study

ROOT = Path(__file__).resolve().parents[1]

KEY = "rig.twin.motors.present_load"
SETTINGS = {
    "default": [],
    "exact (off)": [f"{KEY}.enabled=false"],
    "noise x4": [f"{KEY}.noise_units=6.0"],
    "zero offset x4": [f"{KEY}.offset_units=12.0"],
    "friction band x3": [f"{KEY}.deadband_units=6.0", f"{KEY}.deadband_load_fraction=0.3"],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[111, 112])
    ap.add_argument("--protocols", nargs="+", default=["mixed", "random"])
    ap.add_argument("--routine-s", type=float, default=16.0)
    ap.add_argument("--root", type=Path, default=ROOT / "data" / "present_load")
    ap.add_argument("--models", type=Path, default=ROOT / "models")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "present_load")
    args = ap.parse_args()
    results: dict[str, dict] = {}
    for label, extra in SETTINGS.items():
        tag = "-" + "".join(c for c in label if c.isalnum())
        for protocol, seed in zip(args.protocols, args.seeds, strict=False):
            name = new_session.record_session(args.root, protocol, seed, args.routine_s, extra, tag)
            results.setdefault(label, {})[name] = new_session.evaluate_session(
                args.root, name, args.models, args.routine_s
            )
        print(f"{label}: done", flush=True)
    targets = sorted(next(iter(next(iter(results.values())).values()))["uncalibrated"])
    lines = [
        "# Sensitivity of the shipped models to the XL430 present load",
        "",
        "RMSE against truth on fresh twin sessions after the routine, pooled over "
        f"{len(args.seeds)} sessions, per setting of `{KEY}`.",
        "",
        "| setting | mode | " + " | ".join(targets) + " |",
        "|---|---|" + "---|" * len(targets),
    ]
    for label, by_session in results.items():
        for mode in new_session.MODES:
            cells = []
            for t in targets:
                cells.append(f"{new_session.pooled(by_session, mode, t)['rmse']:.2f}")
            lines.append(f"| {label} | {mode} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    write_study(args.out, text, results)
    print(text)


if __name__ == "__main__":
    main()
