"""``python -m pipeline.session session=<name> labels=camera|none [protocol=<p>]``.

``protocol=<p>`` on the command line records that protocol after the routine
(``record_protocol=true``); without it only the routine is recorded.
"""

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pipeline.cli import run_cli, user_errors
from pipeline.session import format_summary, run


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    # The protocol group always has a choice (the default's); only one the user named is
    # recorded after the routine.
    if any(o.split("=", 1)[0].lstrip("+~") == "protocol" for o in HydraConfig.get().overrides.task):
        cfg.record_protocol = True
    print(format_summary(run(cfg)))


if __name__ == "__main__":
    run_cli(main)
