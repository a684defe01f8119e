"""The face every command shows, so ``make all`` and the commands treat them alike.

A command is a package under ``pipeline/`` with ``run(cfg) -> summary`` (a JSON-able dict typed
by a ``TypedDict`` below), ``format_summary(summary) -> str`` and, where outputs can be up to
date, ``needs_run(cfg) -> bool`` (decided by the stage itself: ``make all`` never looks at
another stage's files). ``python -m pipeline.<command>`` prints ``format_summary(run(cfg))``
under Hydra (``tests/pipeline/test_stage.py`` checks the shape). See docs/pipeline.md.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol, TypedDict, runtime_checkable

#: The stages, in the order ``make all`` runs the first six.
STAGES = ("capture", "extract", "align", "train", "evaluate", "export", "calibrate", "session")


class SessionsSummary(TypedDict):
    """What a per-session stage (extract, align) did: a report per session it processed
    (the stage's own ``<session>`` report, as written beside its output) and a note per session
    it left alone."""

    sessions: dict[str, dict[str, Any]]
    skipped: list[str]


class CaptureSummary(TypedDict, total=False):
    """One capture: the recording, what it holds and how the loop kept time."""

    session: str
    path: str
    complete: bool
    rig: str
    protocol: str
    duration_s: float
    protocol_duration_s: float
    wall_s: float
    frames: int
    board_samples: int
    motor_states: int
    truth_records: int
    clamped_commands: int
    board: dict[str, Any]
    motors: dict[str, Any]
    late_ticks: int
    max_lateness_s: float
    stopped_by: str
    file_mb: float
    live_port: int
    #: ``rig=playback``: which protocol was replayed (the recording's own), and why.
    replayed: str


class TrainSummary(TypedDict, total=False):
    """One training run: its folder, the networks fitted and over which folds."""

    run: str
    out_dir: str
    fits: int
    folds: list[str]
    excluded_label: dict[str, int]
    #: ``{session: why}`` of sessions whose recording was cut short (``run.json`` too).
    truncated: dict[str, str]
    fit_s: float
    wall_s: float


class EvaluateSummary(TypedDict, total=False):
    """``reports/<run>/metrics.json``: every method's figures and the checks."""

    run: str
    sessions: list[str]
    targets: list[str]
    label_error: dict[str, Any]
    methods: dict[str, Any]
    baseline_notes: dict[str, Any]
    thesis_protocols: dict[str, Any]
    excluded_label: dict[str, int]
    checks: dict[str, Any]
    new_session: dict[str, Any]
    figures: list[str]
    timing_s: dict[str, float]
    out_dir: str


class ExportSummary(TypedDict):
    """The run exported and one ``{target, version, path, reused}`` per target."""

    run: str
    run_dir: str
    fold: str
    models: list[dict[str, Any]]


class CalibrateSummary(TypedDict, total=False):
    """One session calibrated: the adapted version per target and its figures."""

    session: str
    labels: str
    targets: dict[str, dict[str, Any]]
    rows: int
    compute_s: float
    routine: dict[str, Any]
    report: str


class SessionSummary(TypedDict, total=False):
    """One ``make session``: the routine recorded, the calibrated bank per target (base, version
    folder, manifest SHA-256, fit), and the protocol recorded after it; or a promotion."""

    session: str
    labels: str
    out_dir: str
    routine_capture: dict[str, Any]
    routine: dict[str, Any]
    targets: dict[str, dict[str, Any]]
    routine_to_bank_s: float
    protocol: dict[str, Any]
    promoted: dict[str, str]
    wall_s: float


@runtime_checkable
class Stage(Protocol):
    """What :data:`STAGES` modules provide (checked by ``tests/pipeline/test_stage.py``)."""

    def run(self, cfg: Any) -> dict[str, Any]: ...

    def needs_run(self, cfg: Any) -> bool: ...

    def format_summary(self, summary: dict[str, Any]) -> str: ...


def stage(name: str) -> Stage:
    """The stage module ``pipeline.<name>``; a :class:`ValueError` names an unknown stage."""
    if name not in STAGES:
        raise ValueError(f"stage {name!r}: not one of {', '.join(STAGES)}")
    module = importlib.import_module(f"pipeline.{name}")
    assert isinstance(module, Stage), f"pipeline.{name} lacks run, needs_run or format_summary"
    return module
