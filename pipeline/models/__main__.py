"""``python -m pipeline.models [models.show=<ref> | models.compare=[<ref>,<ref>]]``."""

import hydra
from omegaconf import DictConfig

from pipeline.cli import run_cli, user_errors
from pipeline.models import format_summary, run


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    print(format_summary(run(cfg)))


if __name__ == "__main__":
    run_cli(main)
