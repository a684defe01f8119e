"""``make twin-report``: the digital twin against the thesis's relations, in ``reports/twin/``.

Drives fresh twin sessions through each relation the thesis reports (:mod:`.relations`: bend
and stretch loss, force and hysteresis of the light, session spread) and measures the thesis
recipe on the thesis's protocols (:mod:`.tuning`, with the record of the twin's tuning), then
writes one plot per relation and ``twin_report.md``: relation | thesis's figure | twin's value |
within tolerance? See docs/pipeline.md (the twin report) and docs/results.md.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypedDict

from omegaconf import DictConfig

from pipeline.config import Config, ConfigError, validate_config
from pipeline.evaluate.report import THESIS_RMSE_DEG
from pipeline.twin_report.relations import (
    Row,
    relation_bend,
    relation_force,
    relation_hysteresis,
    relation_sessions,
    relation_stretch,
)
from pipeline.twin_report.tuning import PROTOCOLS, measure_thesis_recipe, tuning_section
from rig.config import RigConfig

REPORT = "twin_report.md"


class TwinReportSummary(TypedDict):
    """Where the report went, the twin's seed, every row of its table and the plots beside it."""

    out_dir: str
    seed: int
    rows: list[dict[str, Any]]
    plots: list[str]


def write_report(cfg: RigConfig, out: Path, overrides: tuple[str, ...] = ()) -> list[Row]:
    """Drive the twin through every relation; write the plots and ``twin_report.md``.

    ``overrides`` (Hydra ``rig.*=`` overrides) reach the sessions the thesis recipe is
    measured on, so an override of the twin changes its tuning figures too.
    """
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    for relation in (
        relation_bend,
        relation_stretch,
        relation_force,
        relation_hysteresis,
        relation_sessions,
    ):
        rows += relation(cfg, out)
    figures = measure_thesis_recipe(overrides)
    rows += [
        Row(
            f"thesis recipe, {PROTOCOLS[k]}",
            f"{THESIS_RMSE_DEG[k]:.2f} deg (ch. V 5), within +-30 %",
            f"{figures.rmse_deg[k]:.2f} deg (ratio {figures.ratio(k):.2f})",
            figures.within(k),
        )
        for k in PROTOCOLS
    ]
    lines = [
        f"# Digital twin vs the thesis (rig.seed={cfg.seed})",
        "",
        "| relation | thesis's figure | twin's value | within tolerance? |",
        "|---|---|---|---|",
    ]
    lines += [f"| {r.relation} | {r.thesis} | {r.twin} | {'yes' if r.ok else 'NO'} |" for r in rows]
    lines += tuning_section(out, figures)
    (out / REPORT).write_text("\n".join(lines) + "\n")
    return rows


def _out_dir(typed: Config) -> Path:
    return Path(typed.paths.reports) / "twin"


def command_line_rig_overrides() -> tuple[str, ...]:
    """The running Hydra job's ``rig.*=`` overrides but the seed (none outside a Hydra job):
    the sessions the thesis recipe is measured on take the run's twin, not its seed."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return ()
    task = HydraConfig.get().overrides.task
    return tuple(o for o in task if o.startswith("rig.") and not o.startswith("rig.seed="))


def run(
    cfg: DictConfig | Config, rig_overrides: tuple[str, ...] | None = None
) -> TwinReportSummary:
    """Write ``reports/twin/``; ``rig_overrides`` default to the command line's."""
    typed = validate_config(cfg)
    if typed.rig.twin is None:
        raise ConfigError(f"rig: the twin report needs rig=twin, not rig={typed.rig.name}")
    out = _out_dir(typed)
    if rig_overrides is None:
        rig_overrides = command_line_rig_overrides()
    rows = write_report(typed.rig, out, rig_overrides)
    return {
        "out_dir": str(out),
        "seed": typed.rig.seed,
        "rows": [dataclasses.asdict(r) for r in rows],
        "plots": sorted(p.name for p in out.glob("*.png")),
    }


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether ``reports/twin/twin_report.md`` is missing (the report reads no files)."""
    return not (_out_dir(validate_config(cfg)) / REPORT).is_file()


def format_summary(summary: TwinReportSummary) -> str:
    """One line per row (``ok`` or ``NO``), then what was written."""
    lines = [
        f"{'ok ' if r['ok'] else 'NO '} {r['relation']}: {r['twin']} (thesis: {r['thesis']})"
        for r in summary["rows"]
    ]
    lines.append(f"wrote {summary['out_dir']}/{REPORT} and {len(summary['plots'])} plots")
    return "\n".join(lines)
