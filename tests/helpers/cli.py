"""Test helper: a stage command run as ``python -m <module> <args>`` would, in this process."""

from __future__ import annotations

from typing import Any

from pipeline.cli import run_cli, user_errors
from pipeline.config import compose


def run_command(module: Any, args: list[str]) -> int:
    """``python -m <module> <args>`` in this process: its exit status (0 when it returns)."""
    try:
        run_cli(lambda: user_errors(lambda c: print(module.format_summary(module.run(c))))(
            compose(args)), args)  # fmt: skip
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0
