"""Session stage: a new mounting of the finger, from its routine to a calibrated bank.

``python -m pipeline.session session=<name> labels=camera|none [protocol=<p>]`` (``make
session``) records the routine alone into ``<paths.sessions>/<name>/``, extracts and aligns it
in memory, publishes the calibrated bank ``models/<target>/v<N>-<name>-<labels>/``
(:mod:`pipeline.calibrate`) and, with ``protocol=<p>``, records that protocol on the mounting.
``session.json`` is the report; a refused session leaves nothing; ``promote=true`` makes a
recorded session training data. See docs/session_calibration.md (the daily path).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from pipeline.calibrate import (
    CalibrateError,
    fit_bank,
    format_targets,
    recorded_routine,
    touch_bank,
    write_bank,
)
from pipeline.config import Config, PhaseConfig, validate_config
from pipeline.dataset import DatasetError, processed_path, write_processed
from pipeline.files import (
    exclusive_lock,
    markers_path,
    raw_path,
    remove_stale_temporaries,
    replace_folder,
    write_json,
    write_parquet,
)
from pipeline.stage import SessionSummary
from rig.estimator.artifact import calibrated_versions

#: The rest recorded after the routine: the routine's end must be seen, kept short, s.
ROUTINE_TAIL_S = 0.5
#: The report in each session's folder.
REPORT = "session.json"


class SessionError(ValueError):
    """A session that cannot be recorded or calibrated; the message names it and what to do."""


def session_dir(cfg: Config, name: str) -> Path:
    """``<paths.sessions>/<name>``: everything ``make session`` records for ``name``."""
    return Path(cfg.paths.sessions) / name


def routine_name(name: str) -> str:
    """The routine recording of session ``name``."""
    return f"{name}-routine"


def folder_paths(folder: Path) -> dict[str, str]:
    """Stage paths inside a session folder: recordings and tables side by side, the markers
    in ``interim/``."""
    return {"raw": str(folder), "interim": str(folder / "interim"), "processed": str(folder)}


def _with_paths(cfg: Config, folder: Path, **changes: Any) -> Config:
    paths = dataclasses.replace(cfg.paths, **folder_paths(folder))
    return dataclasses.replace(cfg, paths=paths, **changes)


def session_versions(cfg: Config, name: str) -> list[Path]:
    """Every calibrated version folder of session ``name`` under ``paths.models``."""
    models = Path(cfg.paths.models)
    if not models.is_dir():
        return []
    return sorted(
        p
        for target in models.iterdir()
        for p in calibrated_versions(target)
        if p.name.partition("-")[2].rsplit("-", 1)[0] == name  # labels hold no "-"
    )


def check_name(cfg: Config, name: str) -> None:
    """Refuse a name that is a training session, or already recorded or calibrated here
    (without ``overwrite``)."""
    if not name or any(c in name for c in "/\\") or name.startswith("."):
        raise SessionError(f"session: {name!r} is not a plain name (session=<name>)")
    training = [
        p for p in (raw_path(cfg, name), processed_path(cfg.paths.processed, name)) if p.exists()
    ]
    if training or name in cfg.sessions:
        where = training[0] if training else "the default sessions (sessions:)"
        raise SessionError(
            f"{name}: already a training session ({where}); choose another name for the new "
            "mounting"
        )
    if cfg.overwrite:
        return
    done = session_versions(cfg, name)
    if done or session_dir(cfg, name).exists():
        what = done[0] if done else session_dir(cfg, name)
        raise SessionError(
            f"{name}: already calibrated ({what}); pass overwrite=true to calibrate it again, "
            "or choose another name"
        )


def _capture_cfg(cfg: DictConfig, folder: Path, session: str, routine: bool) -> DictConfig:
    """The capture config of one recording in ``folder``: the routine alone (``routine``), or
    the protocol without it."""
    sub = copy.deepcopy(cfg)
    sub.session = session
    sub.overwrite = True  # the folder is this run's own
    for key, path in folder_paths(folder).items():
        sub.paths[key] = path
    sub.protocol.calibrate = routine
    # labels=touch: the routine is the touches (a recording after it keeps the flag, unused).
    sub.protocol.touch = routine and sub.get("labels") == "touch"
    if routine:
        sub.protocol.phases = [PhaseConfig(kind="rest", duration_s=ROUTINE_TAIL_S)]
    return sub


def record(cfg: DictConfig, folder: Path, name: str, routine: bool) -> dict[str, Any]:
    """Capture the routine recording (``routine``) or the protocol recording of session
    ``name`` into ``folder``; a rig that fails is one line naming the session."""
    from pipeline import capture

    sub = _capture_cfg(cfg, folder, routine_name(name) if routine else name, routine)
    try:
        return dict(capture.run(sub))
    except capture.CaptureIncomplete as exc:
        stopped = exc.summary.get("stopped_by")
        if routine:
            raise SessionError(
                f"{name}: the rig failed during the routine ({stopped}); check the rig and run "
                "make session again"
            ) from exc
        raise SessionError(
            f"{name}: the rig failed during the protocol ({stopped}); the calibrated bank and "
            f"the routine are kept in {folder}, what was recorded of the protocol in "
            f"{exc.summary.get('path')}"
        ) from exc


@contextlib.contextmanager
def _staging(cfg: Config, name: str) -> Iterator[Path]:
    """A private folder the session is recorded into; renamed to its own by the caller, and
    removed here if it is still there (a refusal, an error)."""
    root = Path(cfg.paths.sessions)
    root.mkdir(parents=True, exist_ok=True)
    for pattern in (".tmp-*", ".old-*"):  # a killed run's staging or replaced folder
        remove_stale_temporaries(root, pattern)
    tmp = root / f".tmp-{name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_routine_files(tmp: Path, dest: Path, name: str, table: dict[str, Any]) -> None:
    """The routine's markers, processed table and align report, as extract and align write
    them, into ``tmp`` (the report names their paths in ``dest``, where they will be)."""
    from pipeline.align.report import build_report, write_report

    markers = tmp / "interim" / name / "markers.parquet"
    write_parquet(markers, table["markers"])
    out = processed_path(tmp, name)
    write_processed(table["rows"], out)
    final = {key: Path(p) for key, p in folder_paths(dest).items()}
    report = build_report(
        table["aligned"], table["recording"], name, final["raw"] / f"{name}.mcap",
        final["interim"] / name / "markers.parquet", processed_path(final["processed"], name),
    )  # fmt: skip
    write_report(report, table["aligned"], out, plot=False)


def bank_from_routine(
    cfg: Config, recording: Path, name: str, labels: str, dest: Path
) -> tuple[dict[str, Any], dict[str, Any], dict[str, dict[str, Any]]]:
    """Session ``name``'s routine recording to its calibrated bank under ``paths.models``:
    refused without the routine before anything is read of it, extracted and aligned in
    memory (:func:`pipeline.calibrate.recorded_routine`, as ``make calibrate`` reads a
    recording), checked, fitted, written. ``dest`` is the session's folder
    the routine's files will be in. Returns the table, the routine's record and the bank."""
    mount = None
    try:
        table, rows = recorded_routine(cfg, recording, name, labels, routine_name(name))
        if labels == "touch":  # the touches, not the close and release
            fits, mount = touch_bank(cfg, rows, name)
    except (CalibrateError, DatasetError) as exc:
        raise SessionError(f"{exc}; nothing was written") from exc
    if labels != "touch":
        fits = fit_bank(cfg, rows, labels)
    routine = {
        "rows": len(rows),
        "t_s": [float(rows["t_s"].min()), float(rows["t_s"].max())],
        "processed_file": str(processed_path(dest, routine_name(name))),
        "recording": str(dest / recording.name),
        **({"mounting": mount} if mount is not None else {}),
    }
    return table, routine, write_bank(fits, name, labels, routine)


def record_session(cfg: DictConfig, typed: Config) -> SessionSummary:
    """Record, calibrate and (``record_protocol``) go on recording one session."""
    name, labels = str(typed.session), typed.labels
    check_name(typed, name)
    dest = session_dir(typed, name)
    routine = routine_name(name)
    summary: dict[str, Any] = {"session": name, "labels": labels, "out_dir": str(dest)}
    with _staging(typed, name) as tmp:
        t0 = time.perf_counter()
        cap = record(cfg, tmp, name, routine=True)
        summary["routine_capture"] = {
            k: cap[k] for k in ("rig", "duration_s", "frames", "wall_s") if k in cap
        }
        # From the routine's end to the bank on disk (benchmarks/bench_session.py times it).
        t_routine_end = time.perf_counter()
        table, summary["routine"], summary["targets"] = bank_from_routine(
            typed, tmp / f"{routine}.mcap", name, labels, dest
        )
        summary["routine_to_bank_s"] = round(time.perf_counter() - t_routine_end, 3)
        _write_routine_files(tmp, dest, routine, table)
        write_json(tmp / REPORT, summary)
        replace_folder(tmp, dest)  # an earlier one (overwrite=true) swapped out whole
    if typed.record_protocol:
        summary["protocol"] = record_protocol(cfg, typed, dest, name)
        write_json(dest / REPORT, summary)
    summary["wall_s"] = round(time.perf_counter() - t0, 3)
    return summary  # type: ignore[return-value]


def record_protocol(cfg: DictConfig, typed: Config, folder: Path, name: str) -> dict[str, Any]:
    """Record ``protocol`` on the calibrated mounting, then extract and align it whole."""
    from pipeline import align, extract

    cap = record(cfg, folder, name, routine=False)
    sub = _with_paths(typed, folder, session=name, overwrite=True)
    extract.run(sub)
    align.run(sub)
    return {
        "name": typed.protocol.name,
        "recording": cap["path"],
        "duration_s": cap["duration_s"],
        "processed_file": str(processed_path(folder, name)),
    }


def promote(typed: Config) -> SessionSummary:
    """Copy session ``typed.session``'s protocol recording, markers and table into the
    training sessions: the next ``make all`` trains on it."""
    name = str(typed.session)
    folder = session_dir(typed, name)
    src = _with_paths(typed, folder)
    files = {
        raw_path(src, name): raw_path(typed, name),
        markers_path(src, name): markers_path(typed, name),
        processed_path(folder, name): processed_path(typed.paths.processed, name),
    }
    if not folder.is_dir():
        raise SessionError(f"{name}: no recorded session {folder} (record it with make session)")
    if not processed_path(folder, name).is_file():
        raise SessionError(
            f"{name}: {folder} holds only the routine; record a protocol after it "
            f'(make session ARGS="session={name} protocol=<p> overwrite=true") to promote it'
        )
    taken = [d for d in files.values() if d.exists()]
    if taken:
        raise SessionError(f"{name}: already a training session ({taken[0]}); nothing copied")
    for s, d in files.items():
        d.parent.mkdir(parents=True, exist_ok=True)
        tmp = d.with_name(f"{d.name}.tmp-{os.getpid()}")
        shutil.copy2(s, tmp)
        os.replace(tmp, d)
    return {"session": name, "promoted": {str(s): str(d) for s, d in files.items()}}  # type: ignore[typeddict-item]


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether session ``cfg.session`` has no calibrated bank for ``cfg.labels`` yet."""
    typed = validate_config(cfg)
    if not typed.session:
        return True
    report = session_dir(typed, typed.session) / REPORT
    return not report.is_file() or not any(
        p.name.endswith(f"-{typed.session}-{typed.labels}")
        for p in session_versions(typed, typed.session)
    )


def protocol_on_command_line() -> bool:
    """Whether the running Hydra job's overrides name ``protocol`` (never outside a Hydra job):
    the group always has a choice, the default's; only one the user named is recorded."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return False
    task = HydraConfig.get().overrides.task
    return any(o.split("=", 1)[0].lstrip("+~") == "protocol" for o in task)


def run(cfg: DictConfig | Config) -> SessionSummary:
    """Record and calibrate ``cfg.session`` (or, ``promote=true``, promote it); ``protocol=<p>``
    on the command line records that protocol after the routine (``record_protocol=true``)."""
    if isinstance(cfg, DictConfig) and protocol_on_command_line():
        cfg.record_protocol = True
    typed = validate_config(cfg)
    if not typed.session:
        raise SessionError("session: name the new mounting's session (session=<name>)")
    if typed.promote:
        return promote(typed)
    if isinstance(cfg, Config):
        cfg = OmegaConf.structured(cfg)
    lock = Path(typed.paths.sessions) / f".{typed.session}.lock"

    def busy(pid: str) -> SessionError:
        return SessionError(f"{typed.session}: another make session (pid {pid}) is recording it")

    with exclusive_lock(lock, busy):
        return record_session(cfg, typed)


def format_summary(summary: SessionSummary) -> str:
    """The session, its bank per target and, with a protocol, the session's table."""
    s: dict[str, Any] = dict(summary)
    if "promoted" in s:
        return f"session {s['session']}: promoted to a training session\n" + "\n".join(
            f"  {a} -> {b}" for a, b in s["promoted"].items()
        )
    cap = s["routine_capture"]
    lines = [
        f"session {s['session']} (labels: {s['labels']}) -> {s['out_dir']}",
        f"  routine: {cap['duration_s']:.1f} s, {cap['frames']} frames on {cap['rig']}, "
        f"{s['routine']['rows']} rows; calibrated bank on disk {s['routine_to_bank_s']:.2f} s "
        "after the routine's end",
    ]
    if s["labels"] == "none":
        lines.append(
            "  labels=none identified the rest pose only (every joint at its 0 deg stop, no "
            "force): away from rest each target keeps its deployed curve"
        )
    lines += format_targets(s["targets"], s["labels"])
    if "protocol" in s:
        p = s["protocol"]
        lines.append(
            f"  then {p['name']}: {p['duration_s']:.1f} s recorded -> {p['processed_file']}"
        )
    models = Path(next(iter(s["targets"].values()))["path"]).parents[1]
    lines.append(
        f'  load it: rig.estimator.load_all("{models}", session="{s["session"]}", '
        f'labels="{s["labels"]}")'
    )
    return "\n".join(lines)
