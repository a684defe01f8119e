"""Plumbing every stage shares: session paths, staleness, atomic writes, and worker processes.

An atomic write goes to this process's own temporary (:func:`private_tmp`) and is renamed into
place; files that belong together are one :func:`output_set`; a folder is swapped into place whole
by :func:`replace_folder`; :func:`clear_leftovers` removes what a killed writer left. Pool workers
die with their stage (:func:`dies_with_this_process`). See docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import os
import re
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.estimator.manifest import sha256_file

if TYPE_CHECKING:  # annotations only: a stage that writes no table never imports pandas
    import pandas as pd

__all__ = [
    "FileFormatError",
    "atomic_write",
    "clear_leftovers",
    "dies_with_this_process",
    "errors_naming",
    "exchange_folders",
    "exclusive_lock",
    "is_stale",
    "markers_path",
    "output_set",
    "pid_alive",
    "private_tmp",
    "raw_path",
    "read_json",
    "remove_stale_temporaries",
    "replace_folder",
    "select_sessions",
    "session_names",
    "sha256_file",
    "watch_parent",
    "whole_folder",
    "write_json",
    "write_parquet",
    "write_text",
]


class FileFormatError(ValueError):
    """A file is missing or unreadable; the message names it."""


# ------------------------------------------------------------------------------ worker processes
#: How often a worker looks for its parent, s: how long an orphan can outlive its stage.
POLL_S = 0.2
_watching: int | None = None


def watch_parent(parent_pid: int, poll_s: float = POLL_S) -> None:
    """In a worker: exit as soon as ``parent_pid`` is no longer this process's parent.

    Idempotent; does nothing in the parent itself (a pool of one job runs tasks in-process).
    """
    global _watching
    if os.getpid() == parent_pid or _watching == parent_pid:
        return
    _watching = parent_pid
    if os.getppid() != parent_pid:  # the parent died before the watch began
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def dies_with_this_process() -> dict[str, Any]:
    """``initializer``/``initargs`` for a pool (``ProcessPoolExecutor``, joblib's loky
    ``Parallel``) whose workers must exit when this process dies."""
    return {"initializer": watch_parent, "initargs": (os.getpid(),)}


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (signal 0 probes without sending anything)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder: Path, pattern: str) -> list[Path]:
    """Remove ``folder/pattern`` entries named ``*-<pid>`` whose process is gone; return them.

    A temporary of a process still running (a concurrent stage) is left alone.
    """
    removed = []
    for path in sorted(Path(folder).glob(pattern)):
        tail = path.name.rsplit("-", 1)[-1]
        if tail.isdigit() and int(tail) != os.getpid() and pid_alive(int(tail)):
            continue
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            try:
                path.unlink(missing_ok=True)
            except OSError:  # a read-only folder: the stage's own write will say so
                continue
        removed.append(path)
    return removed


# -------------------------------------------------------------------------------- exclusive runs
@contextlib.contextmanager
def exclusive_lock(lock_path: Path, refuse: Callable[[str], Exception]) -> Iterator[None]:
    """Hold ``lock_path`` with ``flock`` for one process at a time, its pid written inside.

    A second holder gets ``refuse(<holder's pid>)`` raised at once instead of waiting. ``flock``
    dies with its process (even a SIGKILL), so a stale lock file never blocks a later run. The
    holder removes the file as it lets go, however the block ends; a process that opened the
    file just before takes the lock only if the path still names the file it locked, so the
    removal never lets two holders in.
    """
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fh = open(lock_path, "a+")  # noqa: SIM115 (closed below, after the unlink)
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "unknown"
            fh.close()
            raise refuse(holder) from None
        except BaseException:
            fh.close()
            raise
        try:
            same = os.stat(lock_path).st_ino == os.fstat(fh.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        fh.close()  # the holder before removed it after this opened it: lock the new one
    try:
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        yield
    finally:
        with contextlib.suppress(OSError):
            lock_path.unlink()
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


# -------------------------------------------------------------------------------- atomic writes
def private_tmp(path: str | os.PathLike[str]) -> Path:
    """``<path>.tmp-<pid>``: this process's temporary for an atomic write of ``path``.

    Two processes writing the same output at once never share a temporary (the later rename
    wins, whole); a dead writer's temporary is removed here first.
    """
    path = Path(path)
    # A killed set writer's temporaries are its new files: finish its set before removing any.
    finish_sets(path.parent)
    remove_stale_temporaries(path.parent, f"{path.name}.tmp-*")
    return path.with_name(f"{path.name}.tmp-{os.getpid()}")


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], Any]) -> Path:
    """Call ``write(tmp)`` on a private temporary, then rename it to ``path`` (folders made).

    An ``OSError`` that does not name the file (a full disk inside pyarrow or zipfile) is
    raised again naming ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = private_tmp(path)
    try:
        with errors_naming(path):
            write(tmp)
            os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


@contextlib.contextmanager
def errors_naming(path: str | os.PathLike[str]) -> Iterator[None]:
    """An ``OSError`` in the block that names no file is raised again naming ``path``
    (:func:`naming`)."""
    try:
        yield
    except OSError as exc:
        named = naming(exc, path)
        if named is exc:
            raise
        raise named from exc


def naming(exc: OSError, path: str | os.PathLike[str]) -> OSError:
    """``exc`` as an ``OSError`` of the same errno whose message names ``path`` (``exc`` itself
    when it names it already); nothing was replaced. A temporary is named by its final file;
    an error already named after a file inside ``path`` is named after ``path`` instead."""
    text = str(exc)
    if str(path) in text:
        return exc
    path = re.sub(r"(\.tmp-\d+)+$", "", str(path))
    reason = getattr(exc, "reason", None) or exc.strerror or text or type(exc).__name__
    code = exc.errno
    if code is None:  # pyarrow's "[errno 28] ...": the errno inside the text
        code = next((c for c in (errno.ENOSPC, errno.EDQUOT) if f"errno {c}]" in text), None)
        if code is not None:
            reason = os.strerror(code)
    named = OSError(f"writing {path}: {reason} (nothing replaced)")
    if code is not None:
        named = OSError(code, f"writing {path}: {reason} (nothing replaced)")
    named.reason = reason  # type: ignore[attr-defined]
    return named


# ----------------------------------------------------------------------------------- output sets
def _pid_gone(name: str) -> bool:
    """Whether the ``-<pid>`` a leftover's name ends in is a process that no longer runs."""
    tail = name.rsplit("-", 1)[-1]
    return tail.isdigit() and int(tail) != os.getpid() and not pid_alive(int(tail))


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """SIGINT and SIGTERM held back for the block (in the main thread; elsewhere nothing):
    a few renames that must happen together are never cut in two by an interrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {
        s: signal.signal(s, lambda signum, frame: caught.append(signum))
        for s in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if caught:
            signal.raise_signal(caught[0])


def _apply_journal(journal: Path) -> None:
    """Do (again) the renames and removals a set's journal lists, then remove the journal."""
    plan = json.loads(journal.read_text())
    for tmp, final in plan["rename"]:
        if os.path.lexists(tmp):
            os.replace(tmp, final)
    for final in plan["remove"]:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(final)
    journal.unlink()


def finish_sets(folder: str | os.PathLike[str]) -> list[Path]:
    """Finish every set in ``folder`` whose writer died after writing its list of renames
    (:meth:`OutputSet.commit`); return the lists applied."""
    done = []
    for journal in sorted(Path(folder).glob(".*.set-*")):
        if _pid_gone(journal.name) and ".tmp-" not in journal.name:
            try:
                _apply_journal(journal)
            except (OSError, ValueError, KeyError, TypeError):
                # Unreadable, or a rename refused: its temporaries go with the leftovers.
                with contextlib.suppress(OSError):
                    journal.unlink()
            done.append(journal)
    return done


def clear_leftovers(folder: str | os.PathLike[str]) -> list[Path]:
    """What killed writers left in ``folder``; return what was removed or completed.

    A set whose journal was written (every file whole, the renames begun) is completed, as its
    writer would have; a ``<name>.old-<pid>`` whose ``<name>`` is gone is put back; then every
    ``*.tmp-<pid>`` and ``*.old-<pid>`` of a dead process is removed. A live writer's files
    are left alone.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    done = finish_sets(folder)
    for old in sorted(folder.glob("*.old-*")):
        final = old.with_name(old.name.rsplit(".old-", 1)[0])
        if _pid_gone(old.name) and not final.exists():
            os.replace(old, final)  # killed between the two renames: the old one is the one
            done.append(old)
    for pattern in ("*.tmp-*", "*.old-*", ".*.tmp-*"):
        done += remove_stale_temporaries(folder, pattern)
    return done


class OutputSet:
    """Files of one folder written as one: see :func:`output_set`."""

    def __init__(self, members: list[Path]) -> None:
        self.members = [Path(m) for m in members]
        self.folder = self.members[0].parent
        self.written: dict[Path, Path] = {}

    def tmp(self, final: str | os.PathLike[str]) -> Path:
        """The temporary to write member ``final`` to; only members written are replaced."""
        final = Path(final)
        if final not in self.members:
            raise ValueError(f"{final}: not a member of this output set")
        tmp = final.with_name(f"{final.name}.tmp-{os.getpid()}")
        self.written[final] = tmp
        return tmp

    def commit(self) -> None:
        """Rename every written member into place and remove the members not written, as one.

        The list of renames is written first (``.<first member>.set-<pid>``): a SIGKILL in the
        instant between two renames leaves it, and the next :func:`clear_leftovers` finishes
        the set. SIGINT and SIGTERM wait until the renames are done.
        """
        missing = [str(t) for t in self.written.values() if not t.exists()]
        if missing:
            raise FileNotFoundError(f"output set: {', '.join(missing)} was never written")
        plan = {
            "rename": [[str(t), str(f)] for f, t in self.written.items()],
            "remove": [str(m) for m in self.members if m not in self.written],
        }
        journal = self.folder / f".{self.members[0].name}.set-{os.getpid()}"
        atomic_write(journal, lambda tmp: tmp.write_text(json.dumps(plan)))
        with deferred_signals():
            _apply_journal(journal)

    def discard(self) -> None:
        for tmp in self.written.values():
            tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def output_set(*members: str | os.PathLike[str]) -> Iterator[OutputSet]:
    """Write the files ``members`` (one folder) as one set: the old set or the new, never a mix.

    Write each member to ``s.tmp(member)``; when the block ends normally every member written
    replaces its old file and every member not written is removed; if it raises, nothing
    changes and the temporaries go. A killed writer's leftovers are cleared first. An
    ``OSError`` that names no file is raised again naming the member's folder.
    """
    s = OutputSet([Path(m) for m in members])
    s.folder.mkdir(parents=True, exist_ok=True)
    clear_leftovers(s.folder)
    try:
        with errors_naming(s.folder):
            yield s
            s.commit()
    except BaseException:
        s.discard()
        raise


@contextlib.contextmanager
def whole_folder(final: Path) -> Iterator[Path]:
    """A new folder for ``final``: yield this process's temporary ``<final>.tmp-<pid>`` (made
    now, so a folder that cannot be written fails before any work); when the block ends
    normally it replaces ``final`` whole (:func:`replace_folder`), else it is removed. An
    ``OSError`` that names no file is raised again naming ``final``."""
    tmp = final.with_name(f"{final.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with errors_naming(final):
            tmp.mkdir(parents=True)
            yield tmp
            replace_folder(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def study_folder(out: Path) -> Iterator[Path]:
    """A study's report folder ``out``, written under its lock and replaced whole.

    The block writes into the yielded temporary, which starts as a copy of ``out``: the files
    another mode of the same study wrote there stay. A second writer is refused at once,
    naming the first one's pid; a block that fails leaves ``out`` as it was.
    """
    lock = out.with_name(f".{out.name}.lock")
    with (
        exclusive_lock(
            lock, lambda pid: RuntimeError(f"{out}: another run (pid {pid}) is writing it")
        ),
        whole_folder(out) as tmp,
    ):
        if out.is_dir():
            shutil.copytree(out, tmp, dirs_exist_ok=True)
        yield tmp


def write_study(
    out: Path,
    text: str,
    metrics: Any = None,
    table: str = "table.md",
    metrics_file: str = "metrics.json",
) -> None:
    """A study's page ``table`` and, unless ``metrics`` is None, its figures as JSON, into
    ``out`` (:func:`study_folder`)."""
    with study_folder(out) as tmp:
        if metrics is not None:
            (tmp / metrics_file).write_text(json.dumps(metrics, indent=2) + "\n")
        (tmp / table).write_text(text if text.endswith("\n") else text + "\n")


def replace_folder(new: Path, final: Path) -> None:
    """Put the whole folder ``new`` at ``final`` in one step; an old ``final`` is removed.

    Linux swaps the two in one ``renameat2(RENAME_EXCHANGE)`` and then removes the old one
    (now at ``new``, a temporary the next :func:`clear_leftovers` removes if this process is
    killed first). Elsewhere the old folder is renamed aside first, and a process killed
    between the two renames leaves it as ``<final>.old-<pid>``.
    """
    if final.exists() and exchange_folders(new, final):
        shutil.rmtree(new, ignore_errors=True)
        return
    if final.exists():
        old = final.with_name(f"{final.name}.old-{os.getpid()}")
        with deferred_signals():
            os.replace(final, old)
            os.replace(new, final)
        shutil.rmtree(old, ignore_errors=True)
        return
    os.replace(new, final)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def exchange_folders(a: Path, b: Path) -> bool:
    """Swap paths ``a`` and ``b`` atomically (Linux ``renameat2``); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if renameat2 is None:
        return False
    rc = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):  # an old kernel or a file system
        return False
    raise OSError(code, f"replacing {b} with {a}: {os.strerror(code)}")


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


def touch_recording(session: str) -> str:
    """The name of the recording of ``session``'s mounting that holds only the touch routine
    (``touch_sessions``)."""
    return f"{session}-touch"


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
