"""Small models trained leave-one-session-out on three twin sessions that began with the
routine and exported, built once per test run (the ``shared_deployed`` fixture): what the
calibrate and session tests adapt. Read it, or copy ``models/`` before writing into it."""

from __future__ import annotations

from pathlib import Path

from pipeline import export, train
from pipeline.config import compose
from pipeline.dataset import processed_path, write_processed
from pipeline.dataset.twin import twin_session
from tests.helpers.shared import built_once

ROUTINE = ["protocol.calibrate=true", "protocol.calibrate_s=10"]
#: A short sweep after the routine keeps the fixture's sessions small.
SHORT = [*ROUTINE, "protocol.phases.1.step_deg=20", "protocol.phases.1.cycles=1"]
#: Every angle target: calibration by touch updates the joints and the total together.
TARGETS = ["theta_total_deg", "theta_dip_deg", "theta_pip_deg", "theta_mcp_deg"]


def deployed(root: Path) -> dict[str, Path]:
    """Build (once per run) into ``root``: ``processed/`` (twin-s1..3), ``outputs/cal``,
    ``models/`` and ``new/fresh.parquet``, a fourth session never trained on."""

    def build(folder: Path) -> None:
        train_dir, new_dir = folder / "processed", folder / "new"
        for seed in (1, 2, 3):
            df = twin_session(seed, "sweep", overrides=SHORT)
            write_processed(df, processed_path(train_dir, f"twin-s{seed}"))
        new = twin_session(9, "sweep", session="fresh", overrides=SHORT)
        write_processed(new, processed_path(new_dir, "fresh"))
        overrides = [
            f"paths.processed={train_dir}", f"paths.outputs={folder / 'outputs'}",
            f"paths.reports={folder / 'reports'}", f"paths.models={folder / 'models'}",
            "split=loso", "run=cal", "train.progress=false",
            f"model.targets=[{','.join(TARGETS)}]", "model.epochs=40", "model.n_restarts=1",
            "model.hidden_units=4", "train.n_jobs=1",
        ]  # fmt: skip
        train.run(compose(overrides))
        export.run(compose([*overrides, "export.run=cal"]))

    built_once(root, build)
    return {"root": root, "models": root / "models", "new": root / "new"}
