"""``python -m pipeline.train key=value ...`` (``-m`` sweeps name each run after its overrides)."""

import hydra
from omegaconf import DictConfig

from pipeline.cli import run_cli, user_errors
from pipeline.train import format_summary, multirun_name, run


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    multirun_name(cfg)
    print(format_summary(run(cfg)))


if __name__ == "__main__":
    run_cli(main)
