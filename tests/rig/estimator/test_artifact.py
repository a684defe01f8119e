"""Artifact verification: every damaged, incomplete or unexpected artifact is refused by name."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline import export
from pipeline.config import compose
from rig.estimator.artifact import (
    CARD,
    MANIFEST,
    MODEL_JSON,
    ONNX,
    WEIGHTS,
    ArtifactError,
    canonical_json,
    list_versions,
    load_artifact,
    resolve_artifact_path,
    verify_manifest,
    write_manifest,
)
from rig.estimator.mlp import load_params
from tests.helpers.run_fixture import make_run


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    fx = make_run(tmp_path_factory.mktemp("artifact"), epochs=20)
    return Path(export.run(compose(fx.overrides()))["models"][0]["path"])


@pytest.fixture
def artifact(exported: Path, tmp_path: Path) -> Path:
    """A private copy of the exported version folder, to damage."""
    dst = tmp_path / "theta_total_deg" / "v1"
    shutil.copytree(exported, dst)
    return dst


def test_a_sealed_artifact_loads_with_its_metadata(artifact: Path) -> None:
    art = load_artifact(artifact)
    assert art.target == "theta_total_deg" and art.version == "v1"
    assert art.inputs == ("flexor_mm", "extensor_mm", "intensity_ratio")
    assert art.units == ("mm", "mm", "1") and art.output_unit == "deg"
    params = load_params(artifact / WEIGHTS)
    np.testing.assert_array_equal(art.train_min, params["x_min"])
    np.testing.assert_array_equal(art.train_max, params["x_max"])
    manifest = json.loads((artifact / MANIFEST).read_text())
    assert sorted(manifest["files"]) == sorted([WEIGHTS, MODEL_JSON, CARD, ONNX])


@pytest.mark.parametrize("name", [WEIGHTS, MODEL_JSON, CARD, ONNX])
@pytest.mark.parametrize("where", [0, 0.5, -1])
def test_a_changed_byte_in_any_file_is_refused(artifact: Path, name: str, where: float) -> None:
    path = artifact / name
    data = bytearray(path.read_bytes())
    i = int(where * len(data)) if where >= 0 else len(data) - 1
    data[i] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match=rf"{name}: SHA-256 .* changed after export"):
        load_artifact(artifact)


def test_every_byte_of_the_manifest_is_protected(artifact: Path) -> None:
    path = artifact / MANIFEST
    original = path.read_bytes()
    for i in range(len(original)):
        data = bytearray(original)
        data[i] ^= 0x01
        path.write_bytes(bytes(data))
        with pytest.raises(ArtifactError, match=r"(manifest\.json|SHA-256|missing|extra)"):
            verify_manifest(artifact)
    path.write_bytes(original)
    load_artifact(artifact)


@pytest.mark.parametrize("name", [WEIGHTS, MODEL_JSON, CARD, ONNX, MANIFEST])
def test_a_missing_file_is_refused(artifact: Path, name: str) -> None:
    (artifact / name).unlink()
    with pytest.raises(ArtifactError, match=rf"{name}: missing"):
        load_artifact(artifact)


@pytest.mark.parametrize("name", [CARD, ONNX])
def test_a_required_file_missing_from_a_resealed_artifact_is_refused(
    artifact: Path, name: str
) -> None:
    (artifact / name).unlink()
    write_manifest(artifact)  # consistent manifest, but the artifact is incomplete
    with pytest.raises(ArtifactError, match=rf"{name}: missing \(every model artifact has one\)"):
        load_artifact(artifact)


@pytest.mark.parametrize("extra", ["notes.txt", "sub/weights.npz"])
def test_an_extra_file_is_refused(artifact: Path, extra: str) -> None:
    (artifact / extra).parent.mkdir(exist_ok=True)
    (artifact / extra).write_text("x")
    with pytest.raises(ArtifactError, match=rf"{extra}: extra file, not listed"):
        load_artifact(artifact)


def _edit_model_json(folder: Path, edit) -> None:
    meta = json.loads((folder / MODEL_JSON).read_text())
    edit(meta)
    (folder / MODEL_JSON).write_text(json.dumps(meta))
    write_manifest(folder)  # re-sealed: only the content check can refuse it now


def test_an_unknown_model_schema_version_is_refused(artifact: Path) -> None:
    _edit_model_json(artifact, lambda m: m.update(schema_version=2))
    with pytest.raises(ArtifactError, match=r"model\.json: unknown schema_version 2"):
        load_artifact(artifact)


def test_an_unknown_manifest_schema_version_is_refused(artifact: Path) -> None:
    manifest = json.loads((artifact / MANIFEST).read_text())
    manifest["schema_version"] = 99
    (artifact / MANIFEST).write_bytes(canonical_json(manifest))
    with pytest.raises(ArtifactError, match=r"manifest\.json: unknown schema_version 99"):
        load_artifact(artifact)


def test_input_names_must_match_the_weights_and_the_caller(artifact: Path) -> None:
    with pytest.raises(ArtifactError, match=r"input-name mismatch.*supplies"):
        load_artifact(artifact, expect_inputs=["flexor_mm", "intensity_ratio", "extensor_mm"])
    load_artifact(artifact, expect_inputs=["flexor_mm", "extensor_mm", "intensity_ratio"])

    def add_input(meta: dict) -> None:
        meta["inputs"].append({"name": "direction", "unit": "1", "train_min": -1, "train_max": 1})

    _edit_model_json(artifact, add_input)
    with pytest.raises(ArtifactError, match=r"model\.json: input-name mismatch: 4 input names"):
        load_artifact(artifact)


def test_scaling_that_disagrees_with_the_weights_is_refused(artifact: Path) -> None:
    _edit_model_json(artifact, lambda m: m["scaling"]["x_max"].__setitem__(0, 99.0))
    with pytest.raises(ArtifactError, match=r"scaling\.x_max disagrees"):
        load_artifact(artifact)


def test_latest_and_explicit_versions_resolve(artifact: Path) -> None:
    target = artifact.parent
    shutil.copytree(artifact, target / "v3")
    _edit_model_json(target / "v3", lambda m: m.update(version="v3"))
    (target / ".tmp-v4-abc").mkdir()  # an export that died before its rename
    (target / "v10x").mkdir()
    assert [n for n, _ in list_versions(target)] == [1, 3]
    assert resolve_artifact_path(target / "latest") == target / "v3"
    assert resolve_artifact_path(target) == target / "v3"
    assert load_artifact(target / "latest").path == target / "v3"
    assert resolve_artifact_path(target / "v1") == target / "v1"
    with pytest.raises(
        ArtifactError, match=r"v2: no such model version \(versions present: v1, v3"
    ):
        resolve_artifact_path(target / "v2")
    with pytest.raises(ArtifactError, match="no model versions"):
        resolve_artifact_path(artifact.parent.parent / "empty_target" / "latest")
    with pytest.raises(ArtifactError, match="no such model folder"):
        resolve_artifact_path(target / "nothing-here")


def test_a_version_copied_under_another_target_is_refused(artifact: Path, tmp_path: Path) -> None:
    other = tmp_path / "models" / "theta_dip_deg" / "v1"
    shutil.copytree(artifact, other)
    with pytest.raises(
        ArtifactError, match=r"target 'theta_total_deg' but .* target 'theta_dip_deg'"
    ):
        load_artifact(other.parent / "latest")


def test_a_renamed_version_folder_is_refused(artifact: Path) -> None:
    renamed = artifact.parent / "v7"
    shutil.copytree(artifact, renamed)
    with pytest.raises(ArtifactError, match=r"version 'v1' but its folder is named 'v7'"):
        load_artifact(artifact.parent / "latest")
    load_artifact(artifact)  # the original still loads


def test_the_caller_may_name_the_target_it_needs(artifact: Path) -> None:
    assert load_artifact(artifact, expect_target="theta_total_deg").target == "theta_total_deg"
    with pytest.raises(
        ArtifactError, match=r"a model of 'theta_total_deg', but 'force_n' is needed"
    ):
        load_artifact(artifact, expect_target="force_n")
