"""A stage-like ``python -m`` command whose task is interrupted inside a string ``exec``.

Usage: ``python -m tests.helpers.interrupted_child``. Dataclasses and namedtuples build their
methods with ``exec``; a Ctrl-C that lands there, during an import, is what this stands for.
"""

from __future__ import annotations

from pipeline.cli import run_cli, user_errors


@user_errors
def task(cfg: dict) -> None:
    exec("raise KeyboardInterrupt", {})


if __name__ == "__main__":
    run_cli(lambda: task({}))
