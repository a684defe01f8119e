"""``make results``: the tables every report wrote, gathered into one dated ``reports/results.md``.

``python -m pipeline.results`` copies the tables of the reports under ``paths.reports``, each
under its report and the date it was written; a missing report is listed as ``not run: make
<target>``, an unreadable one as ``unreadable``. Nothing is computed here. See docs/results.md.
"""

from __future__ import annotations

import datetime
import json
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from pipeline.config import CONFIG_DIR, validate_config
from pipeline.files import write_text

#: The file this command writes, under ``paths.reports``.
RESULTS_FILE = "results.md"

#: Fixed reports: (title, path under ``paths.reports``, the command that writes it).
REPORTS: tuple[tuple[str, str, str], ...] = (
    ("Digital twin against the thesis", "twin/twin_report.md", "make twin-report"),
    ("Anti-slip grasping", "grasp/grasp_report.md", "make grasp-report"),
    ("Stick / pre-slip / slip", "tactile/tactile_report.md", "make tactile-report"),
)
#: Study tables, after the controllers: (title, path, command).
STUDIES: tuple[tuple[str, str, str], ...] = (
    ("New sessions", "new_session/table.md", "make study-new-session"),
    ("Fibre ablation", "fibre_ablation/table.md", "make study-fibre"),
    (
        "Fibre ablation, the press deflecting the finger",
        "fibre_ablation/contact_torque.md",
        "make study-fibre-contact",
    ),
    ("Present-load sensitivity", "present_load/table.md", "make study-present-load"),
    ("Hood springs under the finger's weight", "hood_springs/table.md", "make study-hood-springs"),
    ("The daily path on fresh mountings", "daily_path/table.md", "make study-daily-path"),
    ("Session models richer than the curve", "session_model/table.md", "make study-session-model"),
    ("How far to trust the routine", "routine_trust/table.md", "make study-routine-trust"),
    ("The turn at a reversal", "direction_slip/table.md", "make study-direction"),
    ("More training mountings", "training_mountings/table.md", "make study-mountings"),
    ("Calibration by touch", "touch/table.md", "make study-touch"),
    (
        "The unseen-session protocol, replicated",
        "unseen_session_replicates/table.md",
        "make study-replicates",
    ),
    ("Fig. 8's level on the twin's pad", "fig8_level/table.md", "make study-fig8"),
    (
        "The thesis recipe against the camera labels' error",
        "recipe_labels/table.md",
        "make study-recipe-labels",
    ),
)
EVALUATE_REPORT = "report.md"
CONTROL_DIR = "control"

COPIED = "copied"
NOT_RUN = "not run"

_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")


@dataclass(frozen=True)
class Source:
    """One report: where it is (relative to ``paths.reports``), what writes it, what came of it."""

    title: str
    path: str
    command: str
    #: :data:`COPIED`, :data:`NOT_RUN`, or ``"unreadable: <why>"``.
    state: str
    #: The report file's modification date; ``None`` when it is missing.
    written: datetime.date | None = None


@dataclass(frozen=True)
class ResultsSummary:
    """What :func:`run` wrote."""

    path: Path
    date: datetime.date
    software_version: str
    commit: str | None
    sources: tuple[Source, ...]

    @property
    def missing(self) -> tuple[Source, ...]:
        return tuple(s for s in self.sources if s.state != COPIED)


def git_commit(where: Path | None = None) -> str | None:
    """Short commit of the checkout holding ``where`` (this package by default), with
    ``+ local changes`` when tracked files differ from it; ``None`` outside a git checkout."""
    cwd = Path(where or Path(__file__).resolve().parent)

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, check=True, timeout=10
        )
        return done.stdout.strip()

    try:
        commit = git("rev-parse", "--short=12", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{commit} + local changes" if dirty else commit


def _written(path: Path) -> datetime.date:
    return datetime.date.fromtimestamp(path.stat().st_mtime)


def _relink(line: str, folder: str) -> str:
    """Links and images of a report, made relative to ``paths.reports``; images become links
    (the figures stay in their report's folder)."""

    def fix(m: re.Match[str]) -> str:
        target = m.group(3)
        if not re.match(r"^([a-z]+:|/|#)", target):
            target = f"{folder}/{target}"
        return f"[{m.group(2)}]({target})"

    return _LINK.sub(fix, line)


def _markdown_section(title: str, text: str, rel: str, written: datetime.date) -> list[str]:
    """A markdown report as a section: its title (or ``title``) at level 2, its headings one
    level down, its links relative to ``paths.reports``, and the line saying where it is from."""
    lines = text.rstrip("\n").splitlines()
    if lines and lines[0].startswith("# "):
        title, lines = lines[0][2:].strip(), lines[1:]
    folder = str(Path(rel).parent)
    body, fenced = [], False
    for line in lines:
        if line.startswith("```"):
            fenced = not fenced
        if not fenced and re.match(r"^#{1,5} ", line):
            line = "#" + line
        body.append(line if fenced else _relink(line, folder))
    while body and not body[0].strip():
        body.pop(0)
    return [f"## {title}", "", f"From [{rel}]({rel}), written {written.isoformat()}.", "", *body]


def _control_section(name: str, doc: dict[str, Any], rel: str, written: datetime.date) -> list[str]:
    """A controller's ``metrics.json`` as a table (the control stage writes no markdown)."""
    folder = str(Path(rel).parent)
    stopped = doc.get("stopped_reason") or "no (completed)"
    rows = [
        ("rig", doc.get("rig", "-")),
        ("rig seed", doc.get("seed", "-")),
        ("stopped", stopped),
        ("samples", doc.get("n_samples", "-")),
    ]
    rows += [(f"estimator {k}", v) for k, v in (doc.get("calibration") or {}).items()]
    for key, value in (doc.get("metrics") or {}).items():
        rows.append((key, "n/a" if value is None else format(value, ".6g")))
    return [
        f"## Controller `{name}`",
        "",
        f"From [{rel}]({rel}), written {written.isoformat()}; traces: "
        f"[{folder}/traces.png]({folder}/traces.png).",
        "",
        "| quantity | value |",
        "|---|---|",
        *(f"| {k} | {v} |" for k, v in rows),
    ]


def _read_markdown(reports: Path, title: str, rel: str, command: str) -> tuple[Source, list[str]]:
    path = reports / rel
    if not path.is_file():
        return Source(title, rel, command, NOT_RUN), []
    written = _written(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        return Source(title, rel, command, f"unreadable: {exc}", written), []
    return Source(title, rel, command, COPIED, written), _markdown_section(
        title, text, rel, written
    )


def _read_control(reports: Path, name: str) -> tuple[Source, list[str]]:
    rel = f"{CONTROL_DIR}/{name}/metrics.json"
    title, command = f"Controller `{name}`", f'make control ARGS="controller={name}"'
    path = reports / rel
    if not path.is_file():
        return Source(title, rel, command, NOT_RUN), []
    written = _written(path)
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict):
            raise ValueError("not a JSON object")
        section = _control_section(name, doc, rel, written)
    except (OSError, ValueError, TypeError) as exc:
        return Source(title, rel, command, f"unreadable: {exc}", written), []
    return Source(title, rel, command, COPIED, written), section


def gather(reports: Path, controllers: list[str]) -> list[tuple[Source, list[str]]]:
    """Every report in the order of ``results.md``, each with its section (empty if absent)."""
    out = []
    runs = sorted(p.parent.name for p in reports.glob(f"*/{EVALUATE_REPORT}"))
    for run in runs:
        title = f"Evaluation of run `{run}`"
        out.append(_read_markdown(reports, title, f"{run}/{EVALUATE_REPORT}", "make evaluate"))
    if not runs:
        rel = f"<run>/{EVALUATE_REPORT}"
        out.append((Source("Evaluation", rel, "make evaluate", NOT_RUN), []))
    out += [_read_markdown(reports, *r) for r in REPORTS]
    found = sorted(p.parent.name for p in reports.glob(f"{CONTROL_DIR}/*/metrics.json"))
    out += [_read_control(reports, name) for name in sorted(set(controllers) | set(found))]
    out += [_read_markdown(reports, *s) for s in STUDIES]
    return out


def render(
    sections: list[tuple[Source, list[str]]],
    today: datetime.date,
    software_version: str,
    commit: str | None,
) -> str:
    """The text of ``results.md``."""
    where = f"commit {commit}" if commit else "no git commit (not run from a git checkout)"
    lines = [
        "# Results",
        "",
        f"Written {today.isoformat()} by `make results`: fibercal {software_version}, {where}.",
        "Every table is copied from the report named under its heading, which the command in "
        "the last column writes; run that command again to refresh it, then `make results`.",
        "",
        "| section | report | written | state |",
        "|---|---|---|---|",
    ]
    for src, _ in sections:
        written = src.written.isoformat() if src.written else "-"
        state = src.state
        if src.state == NOT_RUN:
            state = f"not run: `{src.command}`"
        elif src.state != COPIED:
            state = f"{src.state}; rerun `{src.command}`"
        lines.append(f"| {src.title} | `{src.path}` | {written} | {state} |")
    for _, body in sections:
        if body:
            lines += ["", *body]
    return "\n".join(lines) + "\n"


def write_results(
    reports: Path,
    controllers: list[str],
    *,
    today: datetime.date,
    software_version: str,
    commit: str | None,
) -> ResultsSummary:
    """Gather the reports under ``reports`` and write ``reports/results.md`` atomically."""
    reports = Path(reports)
    sections = gather(reports, controllers)
    reports.mkdir(parents=True, exist_ok=True)
    path = write_text(reports / RESULTS_FILE, render(sections, today, software_version, commit))
    return ResultsSummary(path, today, software_version, commit, tuple(src for src, _ in sections))


def run(
    cfg: DictConfig,
    *,
    today: datetime.date | None = None,
    commit: str | None = None,
) -> ResultsSummary:
    """Write ``<paths.reports>/results.md``; ``today`` and ``commit`` default to the date and
    the checkout's commit (given, they make the file reproducible)."""
    from pipeline.control import available_controllers
    from pipeline.recording.records import software_version

    typed = validate_config(cfg)
    return write_results(
        Path(typed.paths.reports),
        available_controllers(CONFIG_DIR),
        today=today or datetime.date.today(),
        software_version=software_version(),
        commit=commit if commit is not None else git_commit(),
    )


def format_summary(summary: ResultsSummary) -> str:
    """A few lines for the terminal: where, how many copied, what is not run."""
    copied = len(summary.sources) - len(summary.missing)
    lines = [f"results -> {summary.path}: {copied} of {len(summary.sources)} reports copied"]
    lines += [f"  {s.title}: {s.state} ({s.command})" for s in summary.missing]
    return "\n".join(lines)
