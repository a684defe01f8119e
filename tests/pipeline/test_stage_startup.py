"""A stage's command starts without the libraries only its work needs.

torch and scikit-learn (seconds of start-up) are imported where a network is fitted, onnx where
an ONNX graph is built, pandas where a table is read or written: a refused, up-to-date or
sweep-launching process never pays for them.
Checked in a fresh interpreter, stage by stage, after importing each stage's ``__main__``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: Stage command -> libraries it must not import at start-up; ordered so each later stage may
#: import what the earlier ones must not (one interpreter checks them all).
NOT_AT_START = {
    "pipeline.capture.__main__": ("pandas", "torch", "sklearn", "onnx"),
    "pipeline.export.__main__": ("pandas", "torch", "sklearn", "onnx"),
    "pipeline.train.__main__": ("torch", "sklearn", "onnx"),
    "pipeline.evaluate.__main__": ("torch", "sklearn", "onnx"),
}


def test_stage_commands_start_without_their_work_libraries() -> None:
    script = textwrap.dedent(
        f"""
        import importlib, json, sys
        found = {{}}
        for module, libs in {NOT_AT_START!r}.items():
            importlib.import_module(module)
            found[module] = [lib for lib in libs if lib in sys.modules]
        print(json.dumps(found))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout) == {m: [] for m in NOT_AT_START}


def test_the_network_class_is_still_importable_from_the_train_stage() -> None:
    from pipeline import train
    from pipeline.train.brnn import BayesianRegularizedMLP, n_parameters
    from rig.estimator.mlp import n_parameters as counted

    assert train.BayesianRegularizedMLP is BayesianRegularizedMLP
    assert n_parameters is counted and n_parameters(4, 3) == 3 * 5 + 3 + 1
