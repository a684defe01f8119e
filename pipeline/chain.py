"""``make all``: run every stage that exists, in order, on the default twin data set.

Stages not built yet are named plainly rather than skipped in silence.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

import numpy as np

from pipeline.config import compose, validate_config
from rig.kinematics import tendon_commands_from_total

#: Stage module, what it makes, and the issue that builds it.
STAGES: tuple[tuple[str, str], ...] = (
    ("capture", "data/raw/<session>.mcap"),
    ("extract", "data/interim/<session>/markers.parquet"),
    ("align", "data/processed/<session>.parquet"),
    ("train", "outputs/<run>/"),
    ("evaluate", "reports/<run>/"),
    ("export", "models/<target>/<version>/"),
)


def main(argv: list[str] | None = None) -> int:
    overrides = list(sys.argv[1:] if argv is None else argv)
    cfg = validate_config(compose(overrides))
    lo, hi = cfg.rig.finger.total_angle_deg
    joints, flexor, extensor = tendon_commands_from_total(np.array([lo, (lo + hi) / 2, hi]))
    print(f"rig '{cfg.rig.name}' ({cfg.rig.kind}), config valid")
    for total, j, f, e in zip((lo, (lo + hi) / 2, hi), joints, flexor, extensor, strict=True):
        print(
            f"  total {total:6.1f} deg -> DIP/PIP/MCP {j[0]:5.1f}/{j[1]:5.1f}/{j[2]:5.1f} deg, "
            f"flexor {f:5.2f} mm, extensor {e:5.2f} mm"
        )
    missing = [name for name, _ in STAGES if importlib.util.find_spec(f"pipeline.{name}") is None]
    for name, product in STAGES:
        state = "not built yet" if name in missing else "available"
        print(f"  stage {name:<9} -> {product:<42} {state}")
    if "capture" not in missing:
        capture_default_sessions(cfg.sessions, overrides)
        for stage in ("extract", "align"):
            if stage in missing:
                break
            process_default_sessions(stage, cfg.sessions, overrides)
    if missing:
        print(f"make all: stopping before '{missing[0]}', which is not built yet.")
    return 0


def capture_default_sessions(sessions: list[str], overrides: list[str]) -> list[Path]:
    """Capture each default twin session (seeded 1, 2, ...) unless its recording exists."""
    from pipeline import capture

    paths = []
    for seed, name in enumerate(sessions, start=1):
        cfg = compose([f"session={name}", f"rig.seed={seed}", *overrides])
        path = capture.session_path(validate_config(cfg))
        if path.exists():
            print(f"capture {name}: {path} exists, reused")
        else:
            print(capture.format_summary(capture.run(cfg)))
        paths.append(path)
    return paths


def process_default_sessions(stage: str, sessions: list[str], overrides: list[str]) -> None:
    """Run a per-session stage (extract, align) on each default session whose output is stale."""
    module = importlib.import_module(f"pipeline.{stage}")
    for name in sessions:
        cfg = validate_config(compose([f"session={name}", "overwrite=true", *overrides]))
        if not module.needs_run(cfg, name):
            print(f"{stage} {name}: up to date, reused")
            continue
        for summary in module.run(cfg)["sessions"].values():
            print(module.format_summary(summary))


if __name__ == "__main__":
    raise SystemExit(main())
