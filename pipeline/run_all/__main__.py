"""``python -m pipeline.run_all key=value ...`` (``make all``)."""

import hydra
from omegaconf import DictConfig

from pipeline.cli import run_cli, user_errors
from pipeline.run_all import format_summary, run


@hydra.main(config_path="../../configs", config_name="run_all", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    print(format_summary(run(cfg)))


if __name__ == "__main__":
    run_cli(main)
