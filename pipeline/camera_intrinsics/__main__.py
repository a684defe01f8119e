"""``python -m pipeline.camera_intrinsics rig=hardware [camera_intrinsics.source=...] ...``."""

import hydra
from omegaconf import DictConfig

from pipeline.camera_intrinsics import format_summary, run
from pipeline.cli import run_cli, user_errors


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    print(format_summary(run(cfg)))


if __name__ == "__main__":
    run_cli(main)
