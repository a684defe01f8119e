"""``python -m pipeline.twin_report``: the twin against the thesis's relations, in reports/twin/."""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pipeline.cli import run_cli, user_errors
from pipeline.config import validate_config
from pipeline.twin_report import write_report


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    typed = validate_config(cfg)
    if typed.rig.twin is None:
        raise SystemExit("twin_report: needs rig=twin")
    out = Path(typed.paths.reports) / "twin"
    # The sessions the thesis recipe is measured on take the run's rig overrides (not its seed).
    task = HydraConfig.get().overrides.task
    rig = tuple(o for o in task if o.startswith("rig.") and not o.startswith("rig.seed="))
    rows = write_report(typed.rig, out, rig)
    for r in rows:
        print(f"{'ok ' if r.ok else 'NO '} {r.relation}: {r.twin} (thesis: {r.thesis})")
    print(f"wrote {out}/twin_report.md and {len(list(out.glob('*.png')))} plots")


if __name__ == "__main__":
    run_cli(main)
