"""Stick / pre-slip / slip detection scored on the twin: ``reports/tactile/``.

``python -m pipeline.tactile.report [rig.seed=3 ...]`` (or ``make tactile-report``) runs the
loading-machine test of ch. I 3 (Figs. 6-7; ``configs/tactile/stickslip.yaml``, any key
overridden as ``tactile.stickslip.<key>=...``) for every
material x indenter x initial normal force, labels every board sample with the real-time
:class:`rig.controllers.grasp.stickslip.PhaseClassifier` (intensity alone, no force input) and with
the named baseline (:class:`rig.controllers.grasp.stickslip.DerivativeBaseline`, a threshold on the
intensity derivative), scores both against the twin's truth and writes

- ``metrics.json``: ``{"phases": {"stick" | "pre_slip" | "slip": {"precision", "recall"}},
  "latency_ms", "false_alarms_per_min", "baseline": {the same keys}}``;
- ``tactile_report.md``: the same, with the slips found and one row per case.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import hydra
import numpy as np
from omegaconf import DictConfig

from pipeline.cli import run_cli, user_errors
from pipeline.config import CONFIG_DIR, ConfigError, validate_config
from pipeline.tactile.settings import StickSlipSettings, check_against_pad, read_settings
from rig.config import TactileConfig
from rig.controllers.grasp.stickslip import (
    PHASES,
    DerivativeBaseline,
    PhaseClassifier,
    StickSlipRecord,
    StickSlipTest,
    classify,
    score_phases,
    simulate_stick_slip,
)

TEST_YAML = Path(CONFIG_DIR) / "tactile" / "stickslip.yaml"
#: Keys of metrics.json (and of its "baseline" block).
METRIC_KEYS = ("phases", "latency_ms", "false_alarms_per_min")


def load_test(path: Path | str = TEST_YAML) -> tuple[StickSlipTest, dict[str, Any]]:
    """The test settings and its case grid from one file without Hydra (errors name the file)."""
    settings: StickSlipSettings = read_settings(StickSlipSettings, path)
    return settings.test(), settings.grid()


def run_cases(
    tac: TactileConfig, test: StickSlipTest, grid: dict[str, Any], seed: int
) -> list[tuple[str, str, float, StickSlipRecord]]:
    """Every material x indenter x force, each with its own noise seed."""
    out = []
    i = 0
    for material in grid["materials"]:
        pad = tac.with_material(material)
        for indenter, mu in grid["indenters"].items():
            for force in grid["normal_forces_n"]:
                rec = simulate_stick_slip(
                    pad, test, mu["mu_static"], mu["mu_coulomb"], float(force), seed * 1000 + i
                )
                out.append((material, indenter, float(force), rec))
                i += 1
    return out


def score_all(
    tac: TactileConfig, cases: list[tuple[str, str, float, StickSlipRecord]], grid: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(classifier score, baseline score)`` over all cases (full :func:`score_phases` output)."""
    recs = [c[3] for c in cases]
    pads = [tac.with_material(c[0]) for c in cases]
    ours = [classify(r, PhaseClassifier(p)) for r, p in zip(recs, pads, strict=True)]
    base = [classify(r, DerivativeBaseline(p)) for r, p in zip(recs, pads, strict=True)]
    args = (grid["match_window_s"], grid["label_tolerance_s"])
    return score_phases(recs, ours, *args), score_phases(recs, base, *args)


def metrics_json(ours: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """Exactly the keys of ``metrics.json``."""
    return {**{k: ours[k] for k in METRIC_KEYS}, "baseline": {k: base[k] for k in METRIC_KEYS}}


def write_report(
    tac: TactileConfig, seed: int, out: Path, settings: StickSlipSettings | None = None
) -> dict[str, Any]:
    """Run, score, write ``metrics.json`` and ``tactile_report.md``; return the metrics.

    ``settings``: the composed ``tactile.stickslip``; ``None`` reads the shipped file.
    """
    if settings is None:
        settings = read_settings(StickSlipSettings, TEST_YAML)
    test, grid = settings.test(), settings.grid()
    cases = run_cases(tac, test, grid, seed)
    ours, base = score_all(tac, cases, grid)
    metrics = metrics_json(ours, base)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    lines = [
        f"# Stick / pre-slip / slip on the twin (seed {seed})",
        "",
        f"{len(cases)} cases of `configs/tactile/stickslip.yaml` (materials x indenters x "
        "normal forces); labels from the intensity alone, scored against the twin's truth "
        f"(tolerance {grid['label_tolerance_s']} s). Figures: `metrics.json`.",
        "",
        "| | "
        + " | ".join(f"{p} precision | {p} recall" for p in PHASES)
        + " | latency ms | false alarms / min | slips found |",
        "|---" * (2 * len(PHASES) + 4) + "|",
    ]
    for name, sc in (("classifier", ours), ("baseline: abs(dI/dt) > threshold", base)):
        cells = [
            f"{sc['phases'][p]['precision']:.3f} | {sc['phases'][p]['recall']:.3f}" for p in PHASES
        ]
        lat = "-" if sc["latency_ms"] is None else f"{sc['latency_ms']:.0f}"
        lines.append(
            f"| {name} | " + " | ".join(cells) + f" | {lat} | {sc['false_alarms_per_min']:.2f}"
            f" | {sc['slips_found']} of {sc['slips_true']} |"
        )
    lines += [
        "",
        "| material | indenter | F0 N | stick / pre-slip / slip samples |",
        "|---|---|---|---|",
    ]
    for material, indenter, force, rec in cases:
        counts = np.bincount(rec.truth, minlength=len(PHASES))
        lines.append(f"| {material} | {indenter} | {force:g} | {' / '.join(map(str, counts))} |")
    (out / "tactile_report.md").write_text("\n".join(lines) + "\n")
    return metrics


def run(cfg: DictConfig) -> dict[str, Any]:
    """Write ``reports/tactile/``; return the metrics and the folder."""
    typed = validate_config(cfg)
    if typed.rig.tactile is None:
        raise ConfigError("rig.tactile: missing from the rig config (configs/rig/common.yaml)")
    assert typed.tactile is not None  # composed from configs/tactile/stickslip.yaml
    check_against_pad(typed.tactile, typed.rig.tactile)
    out = Path(typed.paths.reports) / "tactile"
    metrics = write_report(typed.rig.tactile, typed.rig.seed, out, typed.tactile.stickslip)
    return {"out_dir": str(out), **metrics}


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    """Entry point: ``python -m pipeline.tactile.report [rig.seed=N]``."""
    result = run(cfg)
    for name, sc in (("classifier", result), ("baseline", result["baseline"])):
        ph = ", ".join(
            f"{p} P {sc['phases'][p]['precision']:.2f} R {sc['phases'][p]['recall']:.2f}"
            for p in PHASES
        )
        lat = "-" if sc["latency_ms"] is None else f"{sc['latency_ms']:.0f}"
        print(f"{name}: {ph}; latency {lat} ms; {sc['false_alarms_per_min']:.2f} false alarms/min")
    print(f"wrote {result['out_dir']}/metrics.json and tactile_report.md")


if __name__ == "__main__":
    run_cli(main)
