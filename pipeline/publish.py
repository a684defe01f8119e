"""Publishing a version folder into ``models/<target>/``: every writer of ``models/`` uses this.

Export, calibrate, the session command and the tactile tilt fit all write through
:func:`publish_version`, under the target folder's one lock (:func:`target_lock`). A version is
built in ``<target>/.tmp-<name>-<pid>``, verified, then renamed into place; one that already
exists is swapped with its replacement in one ``renameat2(RENAME_EXCHANGE)``, so a reader finds
the old folder or the new one, never neither. Why, and what each kill leaves:
docs/artifacts.md#publishing-a-version.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pipeline.files import errors_naming, exchange_folders, read_json, write_json
from rig.estimator.artifact import list_versions, version_number

__all__ = [
    "LOCK",
    "REGISTRY",
    "TMP_PREFIX",
    "next_version",
    "publish_version",
    "read_registry",
    "record_issued",
    "target_lock",
]

#: The lock file of a target folder, held with ``flock`` by whichever writer is in it.
LOCK = ".lock"
#: Every version number a target ever issued (numbers are never reused).
REGISTRY = "versions.json"
#: Temporaries of a writer: its version being built, or the version it replaced.
TMP_PREFIX = ".tmp-"
#: A version moved aside by the fallback replace, restored if its writer died before the swap.
OLD_PREFIX = TMP_PREFIX + "old-"

#: Off in the fault tests, which run the two-rename fallback of :func:`_replace`.
_exchange_supported = True

_guard = threading.Lock()
_held: dict[str, tuple[threading.RLock, list[int]]] = {}


def _checkpoint(step: str) -> None:
    """Between the steps of :func:`publish_version`: the fault tests stop a writer here."""


@contextmanager
def target_lock(target_dir: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold ``<target_dir>/.lock`` (waiting for another writer); re-entrant in one process.

    On taking it, whatever temporaries a writer left are cleared (:func:`_clear_temporaries`):
    every writer holds this lock while its temporaries exist, so any found now are a dead one's.
    """
    target_dir = Path(target_dir)
    target_dir.mkdir(parents=True, exist_ok=True)
    key = str(target_dir.resolve())
    with _guard:
        rlock, depth = _held.setdefault(key, (threading.RLock(), [0]))
    with rlock:
        if depth[0]:
            depth[0] += 1
            try:
                yield target_dir
            finally:
                depth[0] -= 1
            return
        with open(target_dir / LOCK, "a+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)  # released by the kernel when the process dies
            depth[0] = 1
            try:
                _clear_temporaries(target_dir)
                yield target_dir
            finally:
                depth[0] = 0
                fcntl.flock(fh, fcntl.LOCK_UN)


def _clear_temporaries(target_dir: Path) -> list[Path]:
    """Remove every temporary in ``target_dir`` (call under its lock); restore a version the
    fallback replace had moved aside when its writer died before putting the new one there."""
    removed = []
    for path in sorted(target_dir.glob(TMP_PREFIX + "*")):
        if path.name.startswith(OLD_PREFIX):
            name = path.name[len(OLD_PREFIX) :].rsplit("-", 1)[0]
            if name and not (target_dir / name).exists():
                os.rename(path, target_dir / name)
                continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def _replace(tmp: Path, dest: Path) -> None:
    """Put ``tmp`` at ``dest`` (an existing folder), leaving the old one at ``tmp``."""
    if _exchange_supported and exchange_folders(tmp, dest):
        return
    # Two renames: a reader may find no version for a moment, but a writer killed between
    # them leaves the old one aside under a name the next writer restores.
    aside = dest.with_name(f"{OLD_PREFIX}{dest.name}-{os.getpid()}")
    os.rename(dest, aside)
    _checkpoint("moved-aside")
    os.rename(tmp, dest)
    os.rename(aside, tmp)


def _permissions(folder: Path) -> None:
    """The one rule of ``models/``: folders ``0o777``, files ``0o666``, less the umask (what
    ``mkdir`` and ``open`` give), whatever a writer copied its files from."""
    mask = os.umask(0)
    os.umask(mask)
    for path in [folder, *folder.rglob("*")]:
        if not path.is_symlink():
            os.chmod(path, (0o777 if path.is_dir() else 0o666) & ~mask)


def publish_version(
    target_dir: str | os.PathLike[str],
    name: str,
    write: Callable[[Path], Any],
    verify: Callable[[Path], Any] | None = None,
    *,
    replace: bool = False,
) -> Path:
    """Build version ``name`` with ``write(folder)``, check it with ``verify(folder)``, publish it
    as ``<target_dir>/<name>``; return that path.

    Takes the target's lock (:func:`target_lock`; re-entrant, so a caller may hold it to pick
    the name). The version gets the one permission rule of ``models/`` (:func:`_permissions`).
    An existing ``name`` is swapped atomically with ``replace=True``.

    Raises
    ------
    FileExistsError
        If ``name`` exists and ``replace`` is false.
    """
    target_dir = Path(target_dir)
    with target_lock(target_dir):
        dest = target_dir / name
        if dest.exists() and not replace:
            raise FileExistsError(f"{dest}: exists; a version is never overwritten")
        tmp = target_dir / f"{TMP_PREFIX}{name}-{os.getpid()}"
        try:
            tmp.mkdir()  # a leftover of this pid went with the lock's clearing
            _checkpoint("created")
            with errors_naming(dest):  # a full disk inside a writer names the version
                write(tmp)
            _permissions(tmp)
            _checkpoint("written")
            if verify is not None:
                verify(tmp)
            _checkpoint("verified")
            if dest.exists():
                _replace(tmp, dest)  # the old version is at tmp now
                _checkpoint("swapped")
            else:
                os.rename(tmp, dest)
            _checkpoint("published")
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return dest


# ------------------------------------------------------------------------------ version numbers
def read_registry(target_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """``versions.json`` of a target (every version ever issued), empty if there is none."""
    path = Path(target_dir) / REGISTRY
    return read_json(path) if path.is_file() else {"target": Path(target_dir).name, "issued": []}


def next_version(target_dir: str | os.PathLike[str]) -> int:
    """One past the highest version issued (registry) or present (folders); call it under the
    target's lock so two writers never take one number."""
    issued = [version_number(e.get("version", "")) for e in read_registry(target_dir)["issued"]]
    present = [n for n, _ in list_versions(target_dir)]
    return max([0, *(n for n in issued if n), *present]) + 1


def record_issued(target_dir: str | os.PathLike[str], entry: dict[str, Any]) -> None:
    """Add ``entry`` (``version`` and what it came from) to the target's registry."""
    with target_lock(target_dir):
        registry = read_registry(target_dir)
        registry["issued"].append(entry)
        write_json(Path(target_dir) / REGISTRY, registry)
