"""Versioned model artifacts: where they live, how they are sealed, how they are verified.

A version is one folder ``models/<target>/<version>/`` (``weights.npz``, ``model.json``,
``card.md``, ``model.onnx``, ``manifest.json``) that :mod:`pipeline.export` writes and the rig
loads with numpy and the standard library alone. :func:`load_artifact` checks every file against
the manifest (:mod:`rig.estimator.manifest`) and ``model.json`` against the weights, and refuses
with an :class:`ArtifactError` naming the file; ``<target>/latest`` is the highest complete
version. See docs/artifacts.md ("Layout", "Versions") and docs/design.md §9.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.estimator.manifest import (
    MANIFEST,
    ArtifactError,
    canonical_json,
    check_schema_version,
    sha256_bytes,
    sha256_file,
    verify_manifest,
    write_manifest,
)
from rig.estimator.mlp import load_params

__all__ = [
    "MANIFEST",
    "Artifact",
    "ArtifactError",
    "calibrated_name",
    "calibrated_sessions",
    "canonical_json",
    "list_calibrated",
    "list_versions",
    "load_artifact",
    "resolve_artifact_path",
    "sha256_bytes",
    "sha256_file",
    "verify_manifest",
    "write_manifest",
]

#: Bumped when the layout or the meaning of a model.json key changes.
SCHEMA_VERSION = 1
#: Schema versions this code can read.
SUPPORTED_SCHEMA_VERSIONS = (1,)

WEIGHTS = "weights.npz"
MODEL_JSON = "model.json"
CARD = "card.md"
ONNX = "model.onnx"
#: Every file an artifact of this schema holds (besides the manifest).
REQUIRED_FILES = (WEIGHTS, MODEL_JSON, CARD, ONNX)

#: Keys model.json must have.
MODEL_KEYS = (
    "schema_version",
    "target",
    "version",
    "software_version",
    "output",
    "inputs",
    "scaling",
    "network",
    "validity",
    "front_end",
    "metrics",
    "training",
    "config",
)

VERSION_RE = re.compile(r"^v([1-9][0-9]*)$")
LATEST = "latest"


# --------------------------------------------------------------------------------------------
# Versions


def version_number(name: str) -> int | None:
    """``3`` for ``"v3"``; ``None`` for anything that is not a version folder name."""
    m = VERSION_RE.match(name)
    return int(m.group(1)) if m else None


def list_versions(target_dir: str | os.PathLike[str]) -> list[tuple[int, Path]]:
    """Version folders of one target, ``(number, path)``, oldest first (temporaries ignored)."""
    target_dir = Path(target_dir)
    if not target_dir.is_dir():
        return []
    out = []
    for child in target_dir.iterdir():
        n = version_number(child.name)
        if n is not None and child.is_dir():
            out.append((n, child))
    return sorted(out)


def calibrated_name(base_version: str, session: str, labels: str) -> str:
    """The folder of ``base_version`` calibrated to ``session`` with ``labels``:
    ``v3-<session>-<labels>`` (``pipeline.calibrate``)."""
    return f"{base_version}-{session}-{labels}"


def list_calibrated(
    target_dir: str | os.PathLike[str], session: str, labels: str
) -> list[tuple[int, Path]]:
    """Versions of one target calibrated to ``session`` with ``labels``, ``(base number,
    path)``, oldest base first; the newest is the last (temporaries ignored)."""
    target_dir = Path(target_dir)
    if not target_dir.is_dir():
        return []
    suffix = calibrated_name("", session, labels)
    out = []
    for child in target_dir.iterdir():
        if child.name.endswith(suffix) and child.is_dir():
            n = version_number(child.name[: -len(suffix)])
            if n is not None:
                out.append((n, child))
    return sorted(out)


def calibrated_versions(target_dir: str | os.PathLike[str]) -> list[Path]:
    """Every calibrated version folder of this target (``v<N>-<session>-<labels>``), by name
    (temporaries ignored)."""
    target_dir = Path(target_dir)
    if not target_dir.is_dir():
        return []
    return sorted(
        child for child in target_dir.iterdir() if _calibrated_part(child.name) and child.is_dir()
    )


def _calibrated_part(name: str) -> str:
    """``<session>-<labels>`` of a calibrated version's folder name; ``""`` for any other."""
    head, sep, rest = name.partition("-")
    return rest if sep and version_number(head) is not None else ""


def calibrated_sessions(target_dir: str | os.PathLike[str]) -> list[str]:
    """The ``<session>-<labels>`` names that have a calibrated version of this target."""
    return sorted({_calibrated_part(p.name) for p in calibrated_versions(target_dir)})


def resolve_artifact_path(path: str | os.PathLike[str]) -> Path:
    """The version folder ``path`` names.

    Accepts a version folder (``models/theta_total_deg/v2``), ``<target>/latest``, or a target
    folder (``models/theta_total_deg``, meaning its latest version).

    Raises
    ------
    ArtifactError
        If the folder, version or target does not exist, or the target has no versions.
    """
    path = Path(path)
    if path.name == LATEST and not path.is_dir():
        target_dir = path.parent
    elif (path / MANIFEST).is_file() or version_number(path.name) is not None:
        if not path.is_dir():
            have = ", ".join(f"v{n}" for n, _ in list_versions(path.parent)) or "none"
            raise ArtifactError(f"{path}: no such model version (versions present: {have})")
        return path
    elif path.is_dir():
        target_dir = path
    else:
        raise ArtifactError(f"{path}: no such model folder")
    versions = list_versions(target_dir)
    if not versions:
        raise ArtifactError(f"{target_dir}: no model versions (run `make export`)")
    return versions[-1][1]


# --------------------------------------------------------------------------------------------
# Loading


@dataclass(frozen=True)
class Artifact:
    """A verified model artifact: its parameters and its metadata.

    Attributes
    ----------
    path
        The version folder.
    target, version
        What the model estimates and which version it is (``"v3"``).
    inputs, units
        Input names in the order the network takes them, and their units.
    train_min, train_max
        Training range of each input (the mapminmax scaling range), shape ``(n_inputs,)``.
    output_unit
        Unit of the estimate.
    params
        Network parameters for :func:`rig.estimator.mlp.mlp_predict_numpy`.
    meta
        The whole of ``model.json``.
    """

    path: Path
    target: str
    version: str
    inputs: tuple[str, ...]
    units: tuple[str, ...]
    train_min: np.ndarray
    train_max: np.ndarray
    output_unit: str
    params: dict[str, Any] = field(repr=False)
    meta: dict[str, Any] = field(repr=False)

    @property
    def validity(self) -> dict[str, Any]:
        """The validity rules recorded at export (range margin, std widening, stale time)."""
        return dict(self.meta["validity"])

    @property
    def front_end(self) -> dict[str, Any]:
        """Front-end parameters: direction deadband, motor and board geometry, I0 rule."""
        return dict(self.meta["front_end"])


def _read_model_json(folder: Path) -> dict[str, Any]:
    path = folder / MODEL_JSON
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise ArtifactError(f"{path}: expected a JSON object")
    check_schema_version(path, meta.get("schema_version"), SUPPORTED_SCHEMA_VERSIONS)
    missing = [k for k in MODEL_KEYS if k not in meta]
    if missing:
        raise ArtifactError(f"{path}: missing keys {missing}")
    return meta


def _check_inputs(folder: Path, meta: dict[str, Any], params: dict[str, Any]) -> None:
    path = folder / MODEL_JSON
    inputs = meta["inputs"]
    if not isinstance(inputs, list) or not inputs:
        raise ArtifactError(f"{path}: 'inputs' must be a non-empty list")
    for i, item in enumerate(inputs):
        if not isinstance(item, dict) or not {"name", "unit", "train_min", "train_max"} <= set(
            item
        ):
            raise ArtifactError(f"{path}: inputs[{i}] needs name, unit, train_min, train_max")
    names = [item["name"] for item in inputs]
    if not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
        raise ArtifactError(f"{path}: input names must be distinct non-empty strings: {names}")
    n_weights = int(np.asarray(params["x_min"]).size)
    if n_weights != len(names):
        raise ArtifactError(
            f"{path}: input-name mismatch: {len(names)} input names {names} but "
            f"{WEIGHTS} takes {n_weights} inputs"
        )
    if params["multi_output"] or np.asarray(params["b2"]).size != 1:
        raise ArtifactError(f"{folder / WEIGHTS}: a model artifact holds one output network")
    scaling = meta["scaling"]
    for key in ("x_min", "x_max", "y_min", "y_max"):
        if key not in scaling:
            raise ArtifactError(f"{path}: scaling lacks {key!r}")
        if not np.array_equal(np.ravel(scaling[key]), np.ravel(params[key])):
            raise ArtifactError(f"{path}: scaling.{key} disagrees with {WEIGHTS}")
    lo = np.array([item["train_min"] for item in inputs], dtype=np.float64)
    hi = np.array([item["train_max"] for item in inputs], dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ArtifactError(f"{path}: training ranges must be finite with min < max")


def _check_location(folder: Path, meta: dict[str, Any]) -> None:
    """The folder must say what ``model.json`` says: ``<target>/<version>`` (or a staging
    folder ``<target>/.tmp-*`` that export or calibrate is verifying before its rename), so a
    copied or renamed version is refused."""
    path = folder / MODEL_JSON
    folder = Path(os.path.abspath(folder))  # "models/x/.." names no target; links stay links
    target, version = meta["target"], meta["version"]
    if not isinstance(target, str) or not isinstance(version, str):
        raise ArtifactError(f"{path}: 'target' and 'version' must be strings")
    if folder.parent.name != target:
        raise ArtifactError(
            f"{path}: target {target!r} but the artifact sits in a folder of target "
            f"{folder.parent.name!r} ({folder}); copy versions only under their own target"
        )
    if folder.name != version and not folder.name.startswith(".tmp-"):
        raise ArtifactError(
            f"{path}: version {version!r} but its folder is named {folder.name!r}; a version "
            "folder is never renamed"
        )


def load_artifact(
    path: str | os.PathLike[str],
    expect_inputs: list[str] | tuple[str, ...] | None = None,
    expect_target: str | None = None,
) -> Artifact:
    """Resolve, verify and load a model artifact (numpy and the standard library only).

    Parameters
    ----------
    path
        A version folder, ``<target>/latest`` or a target folder (see
        :func:`resolve_artifact_path`).
    expect_inputs
        If given, the input names (in order) the caller will supply; any difference is refused.
    expect_target
        If given, the target the caller needs (e.g. a controller's ``theta_total_deg``); a
        model of another target is refused.

    Returns
    -------
    Artifact

    Raises
    ------
    ArtifactError
        Naming the file and the problem (see the module docstring).
    """
    folder = resolve_artifact_path(path)
    manifest = verify_manifest(folder)
    for name in REQUIRED_FILES:
        if name not in manifest["files"]:
            raise ArtifactError(f"{folder / name}: missing (every model artifact has one)")
    meta = _read_model_json(folder)
    _check_location(folder, meta)
    if expect_target is not None and meta["target"] != expect_target:
        raise ArtifactError(
            f"{folder / MODEL_JSON}: a model of {meta['target']!r}, but {expect_target!r} is "
            "needed here"
        )
    try:
        params = load_params(folder / WEIGHTS)
    except ValueError as exc:
        raise ArtifactError(str(exc)) from exc
    try:
        return _build(folder, meta, params, expect_inputs)
    except ArtifactError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError, IndexError) as exc:
        # A re-sealed model.json whose values have the wrong shape or type.
        raise ArtifactError(
            f"{folder / MODEL_JSON}: malformed ({type(exc).__name__}: {exc})"
        ) from exc


def _build(
    folder: Path,
    meta: dict[str, Any],
    params: dict[str, Any],
    expect_inputs: list[str] | tuple[str, ...] | None,
) -> Artifact:
    _check_inputs(folder, meta, params)
    names = tuple(item["name"] for item in meta["inputs"])
    if expect_inputs is not None and tuple(expect_inputs) != names:
        raise ArtifactError(
            f"{folder / MODEL_JSON}: input-name mismatch: the model takes {list(names)}, "
            f"the caller supplies {list(expect_inputs)}"
        )
    if not isinstance(meta["output"], dict):
        raise ArtifactError(f"{folder / MODEL_JSON}: 'output' must be an object")
    return Artifact(
        path=folder,
        target=str(meta["target"]),
        version=str(meta["version"]),
        inputs=names,
        units=tuple(str(item["unit"]) for item in meta["inputs"]),
        train_min=np.array([item["train_min"] for item in meta["inputs"]], dtype=np.float64),
        train_max=np.array([item["train_max"] for item in meta["inputs"]], dtype=np.float64),
        output_unit=str(meta["output"].get("unit", "")),
        params=params,
        meta=meta,
    )
