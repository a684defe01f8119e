"""``python -m pipeline.capture key=value ...``; an incomplete capture prints what it kept."""

import hydra
from omegaconf import DictConfig

from pipeline.capture import CaptureIncomplete, format_summary, run
from pipeline.cli import run_cli, user_errors


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    try:
        print(format_summary(run(cfg)))
    except CaptureIncomplete as exc:
        # What was kept, then user_errors' one line and the exit code the error carries.
        print(format_summary(exc.summary))
        raise


if __name__ == "__main__":
    run_cli(main)
