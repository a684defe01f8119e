"""The tactile pad's tilt fit as a versioned artifact, ``models/tactile_tilt/v<N>/``.

Numpy-free. :mod:`pipeline.tactile.tilt_fit` fits ``f(theta) = p1 theta + p2`` (ch. II 2.2,
Fig. 10) and exports it as the finger models are (``model.json``, ``card.md``, a sealed
``manifest.json``); :func:`load_tactile_fit` verifies the folder and gives the
:class:`TactileFit` a :class:`rig.controllers.grasp.tactile.TactileTiltLine` can use instead
of the thesis's line. See docs/controllers.md,
"Anti-slip grasping and the tactile pad" ("Tilt fit"), and docs/artifacts.md.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.estimator.artifact import resolve_artifact_path
from rig.estimator.manifest import ArtifactError, check_schema_version, verify_manifest

#: Target folder under ``models/``.
TARGET = "tactile_tilt"
MODEL_JSON = "model.json"
CARD = "card.md"
SCHEMA_VERSION = 1
SUPPORTED_SCHEMA_VERSIONS = (1,)
KIND = "tactile_tilt_fit"


@dataclass(frozen=True)
class TactileFit:
    """``f(theta) = p1 theta + p2`` of I/I0 against tilt in degrees, over ``tilt_range_deg``."""

    p1_per_deg: float
    p2: float
    rmse: float
    tilt_range_deg: tuple[float, float]
    n_points: int
    material: str

    def __post_init__(self) -> None:
        if not (math.isfinite(self.p1_per_deg) and self.p1_per_deg < 0):
            raise ValueError(f"TactileFit: p1 must fall with tilt (< 0), got {self.p1_per_deg}")
        if not (math.isfinite(self.p2) and self.p2 > 0):
            raise ValueError(f"TactileFit: p2 must be > 0, got {self.p2}")

    def to_json(self) -> dict[str, Any]:
        """The ``fit`` block of ``model.json``."""
        return {
            "p1_per_deg": self.p1_per_deg,
            "p2": self.p2,
            "rmse": self.rmse,
            "tilt_range_deg": list(self.tilt_range_deg),
            "n_points": self.n_points,
            "material": self.material,
        }


def load_tactile_fit(path: str | os.PathLike[str]) -> TactileFit:
    """Verify and read a tilt-fit artifact (a version folder, ``<target>/latest`` or a target).

    Raises
    ------
    ArtifactError
        Naming the file: manifest or any file changed, missing or extra; unknown schema
        version; not a tilt fit; a key missing or a value out of bounds.
    """
    folder = resolve_artifact_path(path)
    verify_manifest(folder)
    meta_path = folder / MODEL_JSON
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{meta_path}: unreadable ({exc})") from exc
    check_schema_version(meta_path, meta.get("schema_version"), SUPPORTED_SCHEMA_VERSIONS)
    if meta.get("kind") != KIND:
        raise ArtifactError(f"{meta_path}: kind {meta.get('kind')!r} is not {KIND!r}")
    fit = meta.get("fit")
    if not isinstance(fit, dict):
        raise ArtifactError(f"{meta_path}: fit: missing")
    try:
        lo, hi = fit["tilt_range_deg"]
        return TactileFit(
            p1_per_deg=float(fit["p1_per_deg"]),
            p2=float(fit["p2"]),
            rmse=float(fit["rmse"]),
            tilt_range_deg=(float(lo), float(hi)),
            n_points=int(fit["n_points"]),
            material=str(fit["material"]),
        )
    except KeyError as exc:
        raise ArtifactError(f"{meta_path}: fit.{exc.args[0]}: missing") from exc
    except (TypeError, ValueError) as exc:
        raise ArtifactError(f"{meta_path}: fit: {exc}") from exc


def artifact_dir(models_dir: str | os.PathLike[str]) -> Path:
    """``<models_dir>/tactile_tilt``."""
    return Path(models_dir) / TARGET
