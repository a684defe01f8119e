"""The manifest that seals a model artifact: SHA-256 of every file, and of itself.

``manifest.json`` lists every other file of a version folder with its SHA-256 and size, in one
canonical byte form (:func:`canonical_json`) with the digest of its own content, so
:func:`verify_manifest` refuses a changed byte anywhere and names the file. Standard library
only. See docs/artifacts.md ("Versions").
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
#: Bumped when the manifest's layout changes.
MANIFEST_SCHEMA_VERSION = 1
SUPPORTED_MANIFEST_VERSIONS = (1,)


class ArtifactError(ValueError):
    """An artifact is missing, damaged or not what the caller expects; names file and problem."""


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def canonical_json(obj: Any) -> bytes:
    """The one byte form of ``obj`` the manifest is written in (sorted keys, 1-space indent)."""
    return (json.dumps(obj, indent=1, sort_keys=True, ensure_ascii=True) + "\n").encode()


def _files_under(folder: Path) -> list[str]:
    """Every regular file below ``folder`` as a POSIX path relative to it, sorted."""
    out = []
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        for name in files:
            out.append((Path(root) / name).relative_to(folder).as_posix())
    return sorted(out)


def _manifest_digest(schema_version: Any, files: Any) -> str:
    return sha256_bytes(canonical_json({"files": files, "schema_version": schema_version}))


def write_manifest(folder: str | os.PathLike[str]) -> Path:
    """Seal ``folder``: write ``manifest.json`` with the SHA-256 of every other file in it.

    Returns
    -------
    Path
        The manifest written.
    """
    folder = Path(folder)
    files = {
        name: {"sha256": sha256_file(folder / name), "bytes": (folder / name).stat().st_size}
        for name in _files_under(folder)
        if name != MANIFEST
    }
    manifest = {
        "digest": _manifest_digest(MANIFEST_SCHEMA_VERSION, files),
        "files": files,
        "schema_version": MANIFEST_SCHEMA_VERSION,
    }
    path = folder / MANIFEST
    path.write_bytes(canonical_json(manifest))
    return path


def check_schema_version(path: Path | str, version: Any, supported: tuple[int, ...]) -> None:
    """Refuse an artifact file whose ``schema_version`` this fibercal cannot read.

    Raises
    ------
    ArtifactError
        Naming the file, the version found and the ones supported.
    """
    if version not in supported:
        raise ArtifactError(
            f"{path}: unknown schema_version {version!r} (this fibercal reads "
            f"{list(supported)}); export the model again or update fibercal"
        )


def verify_manifest(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """Check every file of ``folder`` against its manifest; return the manifest.

    Raises
    ------
    ArtifactError
        Naming the file: manifest missing, unreadable, edited or of an unknown schema version;
        a listed file missing; a file present but not listed; a file whose bytes changed.
    """
    folder = Path(folder)
    path = folder / MANIFEST
    if not path.is_file():
        raise ArtifactError(f"{path}: missing (not a sealed model artifact)")
    raw = path.read_bytes()
    try:
        manifest = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path}: not valid JSON ({exc}); the manifest was damaged") from exc
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict):
        raise ArtifactError(f"{path}: has no 'files' table")
    version = manifest.get("schema_version")
    check_schema_version(path, version, SUPPORTED_MANIFEST_VERSIONS)
    if raw != canonical_json(manifest):
        raise ArtifactError(f"{path}: bytes differ from its canonical form; it was edited")
    if manifest.get("digest") != _manifest_digest(version, manifest["files"]):
        raise ArtifactError(f"{path}: digest does not match its content; it was edited")
    listed = manifest["files"]
    present = {name for name in _files_under(folder) if name != MANIFEST}
    for name in sorted(set(listed) - present):
        raise ArtifactError(f"{folder / name}: missing (listed in {MANIFEST})")
    for name in sorted(present - set(listed)):
        raise ArtifactError(f"{folder / name}: extra file, not listed in {MANIFEST}")
    for name in sorted(listed):
        entry = listed[name]
        want = entry.get("sha256") if isinstance(entry, dict) else None
        got = sha256_file(folder / name)
        if got != want:
            raise ArtifactError(
                f"{folder / name}: SHA-256 {got[:16]}... does not match the manifest's "
                f"{str(want)[:16]}...; the file changed after export"
            )
    return manifest
