"""``rig`` imports with numpy alone: heavy and vendor libraries are blocked in a subprocess."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

BLOCKED = (
    "torch",
    "cv2",
    "pandas",
    "hydra",
    "omegaconf",
    "sklearn",
    "matplotlib",
    "mcap",
    "serial",
    "dynamixel_sdk",
    "pyk4a",
    "pyorbbecsdk",
    "av",
    "onnxruntime",
    "pipeline",
)


def test_rig_imports_with_numpy_alone() -> None:
    script = textwrap.dedent(
        f"""
        import importlib, pkgutil, sys
        blocked = {BLOCKED!r}

        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in blocked:
                    raise ImportError(f"blocked in this test: {{name}}")
                return None

        sys.meta_path.insert(0, Block())
        import rig
        names = [m.name for m in pkgutil.walk_packages(rig.__path__, "rig.")]
        for name in names:
            importlib.import_module(name)
        print(len(names))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.strip()) >= 3


def test_kinematics_defaults_read_yaml_lazily() -> None:
    # The default geometry comes from configs/rig/*.yaml, read on first use, not at import.
    script = "import sys, rig.kinematics; print('yaml' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"
