"""Command-line errors: one clear line and a non-zero exit, never a traceback for a user's mistake.

Every command's ``__main__`` runs through :func:`run_cli`, its Hydra task wrapped by
:func:`user_errors`: a bad override is one line naming the key (exit 2), an error a user can
cause is ``error: <message>`` (exit 1, or the error's ``exit_code``), an interrupt exits 128 +
the signal number; ``debug=true`` or ``HYDRA_FULL_ERROR=1`` shows the traceback. For one job
:func:`run_cli` skips Hydra's first compose (it only reads ``hydra.mode``). See
docs/pipeline.md (running a stage) and docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import sys
from collections.abc import Callable, Iterator
from typing import Any

from rig.estimator.front_end import NotZeroedError
from rig.interfaces import DeviceError

#: Errors a user can cause from the command line (everything else is a bug: traceback).
USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    OSError,
    DeviceError,
    NotZeroedError,
    RuntimeError,
)
#: Lines of OmegaConf's messages that repeat the key or name internal classes.
_OMEGACONF_NOISE = ("full_key:", "object_type=", "reference_type=")
#: Exit status of a config the overrides cannot compose.
EXIT_CONFIG = 2
#: Per :func:`run_cli` call: whether the task function began (an error before it is the config's),
#: and whether ``HYDRA_FULL_ERROR`` is this module's, not the user's.
_CALL = {"task_started": False, "full_error_ours": False}


def debug_requested(argv: list[str] | None = None, cfg: Any = None) -> bool:
    """Whether the user asked for tracebacks (``HYDRA_FULL_ERROR=1`` or ``debug=true``)."""
    if os.environ.get("HYDRA_FULL_ERROR", "") not in ("", "0") and not _CALL["full_error_ours"]:
        return True
    if cfg is not None:
        try:
            return bool(cfg.get("debug", False))
        except Exception:
            return False
    args = sys.argv[1:] if argv is None else argv
    return any(a.lower() in ("debug=true", "+debug=true", "debug=1") for a in args)


def one_line(exc: BaseException) -> str:
    """The exception as one line: its key first (OmegaConf's ``full_key``), lines joined."""
    parts = []
    for e in (exc, exc.__cause__):
        if e is None:
            continue
        key = getattr(e, "full_key", None)
        text = _join_lines(str(e))
        if key and not text.startswith(f"{key}:"):
            text = f"{key}: {text}"
        elif not key and (named := _full_key_line(str(e))) and f"{named}:" not in text:
            text = f"{named}: {text}"  # a group file's bad value: Hydra keeps the key in text
        if text and text not in parts:
            parts.append(text)
    return " - ".join(parts) or type(exc).__name__


def _full_key_line(message: str) -> str | None:
    """The key of OmegaConf's ``full_key: <key>`` line in ``message``, if it has one."""
    for line in message.splitlines():
        if line.strip().startswith("full_key:"):
            return line.split(":", 1)[1].strip() or None
    return None


def _join_lines(message: str) -> str:
    """Hydra's and OmegaConf's multi-line messages as one: a line ending in ``:`` lists the
    lines after it; the config search path and the repeated key are left out."""
    out: list[str] = []
    listing = False
    for raw in message.splitlines():
        line = raw.strip()
        if line.startswith("Config search path"):
            break
        if not line or line.startswith(_OMEGACONF_NOISE):
            listing = listing and bool(line)
            continue
        if listing and raw[:1] in (" ", "\t"):
            out[-1] += (" " if out[-1].endswith(":") else ", ") + line
            continue
        listing = line.endswith(":")
        out.append(line.rstrip("."))
    return "; ".join(out)


def check_overrides(argv: list[str]) -> bool:
    """Parse ``argv``'s overrides; raise a one-line ``ValueError`` for a malformed one.

    Returns whether Hydra will compose and run one job from them (no flag such as ``-m`` or
    ``--cfg``, no sweep), where :func:`run_cli` turns a compose error into one line.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    if any(a.startswith("-") for a in argv):
        return False
    parser = OverridesParser.create()
    for a in argv:
        try:
            (override,) = parser.parse_overrides([a])
        except Exception as exc:
            raise ValueError(f"override {a!r}: {one_line(exc)}") from None
        if override.is_sweep_override():
            return False
    return True


@contextlib.contextmanager
def _one_job_compose(argv: list[str]) -> Iterator[None]:
    """Hydra's compose errors raised, not printed, and its ``hydra.mode`` compose skipped
    (the module docstring), for the duration of one job's ``main``."""
    from hydra._internal.hydra import Hydra

    saved_env = os.environ.get("HYDRA_FULL_ERROR")
    saved_mode = Hydra.get_mode
    os.environ["HYDRA_FULL_ERROR"] = "1"
    _CALL["full_error_ours"] = True
    if not any("hydra.mode" in a for a in argv):
        Hydra.get_mode = lambda self, config_name, overrides: None  # type: ignore[method-assign]
    try:
        yield
    finally:
        Hydra.get_mode = saved_mode  # type: ignore[method-assign]
        _CALL["full_error_ours"] = False
        if saved_env is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = saved_env


class Interrupted(KeyboardInterrupt):
    """SIGTERM (or another signal) as an interrupt: ``finally`` blocks and pools' shutdown run."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


def _raise_interrupted(signum: int, frame: Any) -> None:
    raise Interrupted(signum)


@contextlib.contextmanager
def _sigterm_interrupts(restore: bool = True) -> Iterator[None]:
    """SIGTERM raises :class:`Interrupted` in the main thread for the block (elsewhere, or
    where a handler of the program's own is set, nothing changes); ``restore=False`` leaves
    it so after the block, for a process about to end (a signal between the block and the
    end is then still told, not Python's silent death by SIGTERM)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous not in (signal.SIG_DFL, None):
        yield
        return
    signal.signal(signal.SIGTERM, _raise_interrupted)
    try:
        yield
    finally:
        if restore:
            signal.signal(signal.SIGTERM, previous)


def _interrupted(exc: KeyboardInterrupt) -> SystemExit:
    """Say ``error: interrupted (<signal>)``; the exit to raise: 128 + the signal number."""
    signum = getattr(exc, "signum", signal.SIGINT)
    print(f"error: interrupted ({signal.Signals(signum).name})", file=sys.stderr)
    return SystemExit(128 + signum)


def run_cli(main: Callable[[], Any], argv: list[str] | None = None) -> None:
    """Run a Hydra ``main`` after checking its overrides (see the module docstring)."""
    args = sys.argv[1:] if argv is None else argv
    one_job = False
    _CALL["task_started"] = False
    if not debug_requested(args):
        try:
            one_job = check_overrides(args)
        except Exception as exc:  # Hydra's parser raises many types for a malformed override
            print(f"error: {one_line(exc)}", file=sys.stderr)
            raise SystemExit(EXIT_CONFIG) from None
    try:
        with (
            _sigterm_interrupts(restore=argv is not None),
            _one_job_compose(args) if one_job else contextlib.nullcontext(),
        ):
            main()
    except KeyboardInterrupt as exc:
        # A signal after the task function returned (Hydra's teardown, worker pools shutting
        # down) is still one line and 128 + the signal, not Python's own exit by SIGINT.
        if debug_requested(args):
            raise
        raise _interrupted(exc) from None
    except Exception as exc:  # Hydra and OmegaConf raise many types for a bad override
        if not one_job or _CALL["task_started"]:
            raise  # a bug in the task keeps its traceback
        print(f"error: {one_line(exc)}", file=sys.stderr)
        raise SystemExit(EXIT_CONFIG) from None
    finally:
        if argv is None:
            # The command has ended and said so; a Ctrl-C now would only break the
            # interpreter's exit (pool and thread shutdown at exit) into Python's own report.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        # CPython marks a KeyboardInterrupt that ends the code of a string ``exec`` as
        # unhandled even when a caller catches it, and a ``python -m`` process so marked dies
        # by SIGINT after its SystemExit, whatever the status. Interrupts do land in such code
        # (dataclasses and namedtuples build their methods with ``exec``, during an import).
        # The next string ``exec`` resets the mark: the exit stays the one this command chose.
        exec("")


def user_errors(task: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a Hydra task function: a user error is one ``error:`` line and a non-zero exit."""

    @functools.wraps(task)
    def wrapper(cfg: Any) -> Any:
        _CALL["task_started"] = True
        try:
            return task(cfg)
        except KeyboardInterrupt as exc:
            if debug_requested(cfg=cfg):
                raise
            raise _interrupted(exc) from None
        except USER_ERRORS as exc:
            if debug_requested(cfg=cfg):
                raise
            print(f"error: {one_line(exc)}", file=sys.stderr)
            raise SystemExit(getattr(exc, "exit_code", 1)) from None

    return wrapper
