"""Plumbing every stage shares: session paths, staleness, and atomic writes of files.

An atomic write goes to this process's own temporary (:func:`private_tmp`) and is renamed into
place, so a crash or a kill leaves the old file or the new one, never half of either, and two
writers of one path never share a temporary.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.workers import remove_stale_temporaries
from rig.manifest import sha256_file

if TYPE_CHECKING:  # annotations only: a stage that writes no table never imports pandas
    import pandas as pd

__all__ = [
    "FileFormatError",
    "atomic_write",
    "exclusive_lock",
    "is_stale",
    "markers_path",
    "private_tmp",
    "raw_path",
    "read_json",
    "select_sessions",
    "session_names",
    "sha256_file",
    "write_json",
    "write_parquet",
    "write_text",
]


class FileFormatError(ValueError):
    """A file is missing or unreadable; the message names it."""


# -------------------------------------------------------------------------------- exclusive runs
@contextlib.contextmanager
def exclusive_lock(lock_path: Path, refuse: Callable[[str], Exception]) -> Iterator[None]:
    """Hold ``lock_path`` with ``flock`` for one process at a time, its pid written inside.

    A second holder gets ``refuse(<holder's pid>)`` raised at once instead of waiting. ``flock``
    dies with its process (even a SIGKILL), so a stale lock file never blocks a later run; the
    file itself stays (removing it would race a waiting run).
    """
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "a+") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            raise refuse(fh.read().strip() or "unknown") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


# -------------------------------------------------------------------------------- atomic writes
def private_tmp(path: str | os.PathLike[str]) -> Path:
    """``<path>.tmp-<pid>``: this process's temporary for an atomic write of ``path``.

    Two processes writing the same output at once never share a temporary (the later rename
    wins, whole); a dead writer's temporary is removed here first.
    """
    path = Path(path)
    remove_stale_temporaries(path.parent, f"{path.name}.tmp-*")
    return path.with_name(f"{path.name}.tmp-{os.getpid()}")


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], Any]) -> Path:
    """Call ``write(tmp)`` on a private temporary, then rename it to ``path`` (folders made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = private_tmp(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: str | os.PathLike[str], data: dict[str, Any]) -> Path:
    """Write indented JSON atomically, numpy values and paths converted."""
    text = json.dumps(_jsonable(data), indent=2) + "\n"
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write a text file atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def write_parquet(path: str | os.PathLike[str], df: pd.DataFrame) -> Path:
    """Write ``df`` (without its index) to a parquet file atomically."""
    return atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False))


def read_json(
    path: str | os.PathLike[str], error: type[ValueError] = FileFormatError
) -> dict[str, Any]:
    """Read a JSON file; a missing or malformed one raises ``error`` naming it."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: missing")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON ({exc})") from exc


# ------------------------------------------------------------------------- sessions and staleness
def raw_path(cfg: Any, session: str) -> Path:
    """``<paths.raw>/<session>.mcap``."""
    return Path(cfg.paths.raw) / f"{session}.mcap"


def markers_path(cfg: Any, session: str) -> Path:
    """``<paths.interim>/<session>/markers.parquet``."""
    return Path(cfg.paths.interim) / session / "markers.parquet"


def session_names(cfg: Any, session: str | None = None) -> list[str]:
    """``session`` (default ``cfg.session``) alone, or every finished recording under
    ``paths.raw`` when neither is set."""
    session = session or cfg.session
    if session:
        return [session]
    return sorted(p.stem for p in Path(cfg.paths.raw).glob("*.mcap"))


def routine_recording(session: str, length_s: float) -> str:
    """The name of the recording of ``session``'s mounting that holds only a routine of
    ``length_s`` (``routine_sessions``, ``routine_lengths_s``)."""
    return f"{session}-routine{length_s:g}s"


def routine_paths(cfg: Any) -> dict[str, Path]:
    """Where the routine recordings' stages read and write: ``raw``, ``interim`` and
    ``processed`` under ``paths.routines``."""
    root = Path(cfg.paths.routines)
    return {key: root / key for key in ("raw", "interim", "processed")}


def is_stale(output: Path, inputs: list[Path]) -> bool:
    """Whether ``output`` is missing or older than any of ``inputs``."""
    if not output.exists():
        return True
    mtime = output.stat().st_mtime
    return any(p.exists() and p.stat().st_mtime > mtime for p in inputs)


def select_sessions(
    cfg: Any, stale: Callable[[str], bool], stage: str
) -> tuple[list[str], list[str]]:
    """Sessions a stage should process, and messages about those it leaves alone.

    With ``session=<name>`` that one (its recording must exist; an existing output is refused
    later unless ``overwrite=true``). Without it, every ``*.mcap`` under ``paths.raw`` for which
    ``stale(name)`` holds (output missing or older than its input), or every one with
    ``overwrite=true``; unfinished captures (``*.mcap.partial``) are skipped with a message.
    """
    raw = Path(cfg.paths.raw)
    if not raw.is_dir():
        raise FileNotFoundError(f"paths.raw: {raw} is not a folder (no recordings there)")
    if cfg.session:
        path = raw_path(cfg, cfg.session)
        if not path.exists():
            partial = path.with_suffix(".mcap.partial")
            hint = (
                f" (only an unfinished capture, {partial.name}, is there)"
                if partial.exists()
                else ""
            )
            raise FileNotFoundError(f"{cfg.session}: no recording {path}{hint}")
        return [cfg.session], []
    notes = [
        f"{p.name}: unfinished capture, skipped (finish or rename it to .mcap to {stage} it)"
        for p in sorted(raw.glob("*.mcap.partial"))
    ]
    chosen = []
    for p in sorted(raw.glob("*.mcap")):
        name = p.stem
        if cfg.overwrite or stale(name):
            chosen.append(name)
        else:
            notes.append(f"{name}: {stage} output is up to date, skipped")
    if not chosen and not notes:
        raise FileNotFoundError(f"paths.raw: {raw} holds no recordings (run `make capture` first)")
    return chosen, notes
