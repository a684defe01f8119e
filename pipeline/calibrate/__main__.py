"""``python -m pipeline.calibrate session=<name> labels=camera|none|touch``."""

import hydra
from omegaconf import DictConfig

from pipeline.calibrate import format_summary, run
from pipeline.cli import run_cli, user_errors


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    print(format_summary(run(cfg)))


if __name__ == "__main__":
    run_cli(main)
