"""The goals that stand (``configs/evaluation/goals.yaml``), checked on an evaluation's figures.

:func:`load_goals` reads and checks the file; :func:`build_checks` marks every cell of every goal
met or NOT met with its goal value (None: nothing measured it); :func:`first_design_ratios`
gives the first design targets' ratios as context; :func:`losses` lists every place fibercal's
RMSE is above a baseline's. See docs/results.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pipeline.config import CONFIG_DIR
from pipeline.folds import ANGLE_TARGETS
from rig.estimator.session_calibration import LABEL_MODES

GOALS_PATH = Path(CONFIG_DIR) / "evaluation" / "goals.yaml"
SECTIONS = (
    "daily_path", "touch", "coverage", "baselines", "thesis_unseen", "first_design_targets"
)  # fmt: skip
#: The run's protocols a goal can name (``pipeline.folds``): the random split, unseen sessions.
PROTOCOLS = ("random", "loso")


class GoalsError(ValueError):
    """A goals file that cannot be read as goals; the message names the file and key."""


def unit_of(target: str) -> str:
    """Unit from a target's suffix: ``_deg`` -> deg, ``_n`` -> N."""
    return "deg" if target.endswith("_deg") else "N" if target.endswith("_n") else ""


def _band(path: Path, key: str, value: Any) -> list[float]:
    ok = isinstance(value, list) and len(value) == 2
    if ok and all(isinstance(v, int | float) for v in value) and 0 <= value[0] < value[1] <= 1:
        return [float(v) for v in value]
    raise GoalsError(f"{path}: {key}: a band [low, high] within 0-1, got {value!r}")


def _positive(path: Path, key: str, value: Any) -> float:
    if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
        return float(value)
    raise GoalsError(f"{path}: {key}: a positive number, got {value!r}")


def load_goals(path: Path = GOALS_PATH) -> dict[str, Any]:
    """The goals file, every key checked (types and ranges); raises :class:`GoalsError`."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise GoalsError(f"{path}: cannot be read as YAML ({exc})") from None
    if not isinstance(data, dict) or set(data) != set(SECTIONS):
        got = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise GoalsError(f"{path}: needs exactly the sections {list(SECTIONS)}, got {got}")
    for section in SECTIONS:
        if not isinstance(data[section], dict):
            raise GoalsError(f"{path}: {section}: a mapping, got {data[section]!r}")
    d = data["daily_path"]
    _band(path, "daily_path.coverage_95", d.get("coverage_95"))
    _positive(path, "daily_path.max_rmse_deg", d.get("max_rmse_deg"))
    if _positive(path, "daily_path.min_valid_fraction", d.get("min_valid_fraction")) > 1:
        raise GoalsError(f"{path}: daily_path.min_valid_fraction: a share in (0, 1]")
    _names(path, "daily_path.targets", d.get("targets"), ANGLE_TARGETS)
    _one_of(path, "daily_path.mode", d.get("mode"), LABEL_MODES)
    t = data["touch"]
    _band(path, "touch.coverage_95", t.get("coverage_95"))
    for key in ("max_total_rmse_deg", "max_joint_rmse_deg"):
        _positive(path, f"touch.{key}", t.get(key))
    if _positive(path, "touch.min_valid_fraction", t.get("min_valid_fraction")) > 1:
        raise GoalsError(f"{path}: touch.min_valid_fraction: a share in (0, 1]")
    _band(path, "coverage.coverage_95", data["coverage"].get("coverage_95"))
    _one_of(path, "baselines.target", data["baselines"].get("target"), ANGLE_TARGETS)
    _names(path, "baselines.protocols", data["baselines"].get("protocols"), PROTOCOLS)
    _names(path, "thesis_unseen.modes", data["thesis_unseen"].get("modes"), LABEL_MODES)
    _positive(path, "thesis_unseen.max_ratio", data["thesis_unseen"].get("max_ratio"))
    _names(path, "first_design_targets", list(data["first_design_targets"]), PROTOCOLS)
    for kind, value in data["first_design_targets"].items():
        _positive(path, f"first_design_targets.{kind}", value)
    return data


def _one_of(path: Path, key: str, value: Any, known: tuple[str, ...]) -> None:
    if value not in known:
        raise GoalsError(f"{path}: {key}: one of {list(known)}, got {value!r}")


def _names(path: Path, key: str, value: Any, known: tuple[str, ...]) -> None:
    if not isinstance(value, list) or not value or any(v not in known for v in value):
        raise GoalsError(f"{path}: {key}: a list of {list(known)}, got {value!r}")


def _cell(name: str, value: Any, goal: str, unit: str, met: bool | None) -> dict[str, Any]:
    ok = value is not None and np.isfinite(value)
    return {"name": name, "value": float(value) if ok else None, "goal": goal, "unit": unit,
            "met": bool(met) if ok and met is not None else None}  # fmt: skip


def _verdict(cells: list[dict[str, Any]]) -> bool | None:
    """Met when every measured cell is, NOT met when one is not; None when none is measured."""
    measured = [c["met"] for c in cells if c["met"] is not None]
    return all(measured) if measured else None


def _valid_cell(name: str, share: float | None, goal: float) -> dict[str, Any]:
    """A share of valid rows against its goal, in per cent: a share just under 1 would print
    as 1.00."""
    pct = None if share is None else 100.0 * share
    return _cell(name, pct, f">= {100 * goal:g}", "%", share is not None and share >= goal)


def _in(band: list[float], v: Any) -> bool | None:
    return None if v is None or not np.isfinite(v) else band[0] <= v <= band[1]


def build_checks(m: dict[str, Any], goals: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every goal of ``goals`` on the figures of ``m`` (``metrics.json``): ``{check: {"goal",
    "source", "cells": [{name, value, goal, unit, met}], "met", "note"?}}``."""
    out: dict[str, dict[str, Any]] = {}
    d = goals["daily_path"]
    mode, ns = d["mode"], m.get("new_session") or {}
    rmse_cells, cover_cells = [], []
    lo, hi = d["coverage_95"]
    for target in d["targets"]:
        fig = (ns.get(target) or {}).get(mode) or {}
        rmse = fig.get("rmse_truth")
        limit = d["max_rmse_deg"]
        rmse_cells.append(_cell(target, rmse, f"<= {limit:g}", "deg", rmse is not None
                                and rmse <= limit))  # fmt: skip
        cov = fig.get("coverage")
        cover_cells.append(_cell(target, cov, f"{lo:.2f}-{hi:.2f}", "", _in([lo, hi], cov)))
    where = f"an unseen session after its {mode} routine, vs truth on the rows after it"
    no_data = None if ns else "no session of the run began with the routine: nothing measured"
    out["daily_path_rmse"] = {"goal": f"RMSE, {where}", "source": d["source"],
                              "cells": rmse_cells, "met": _verdict(rmse_cells)}  # fmt: skip
    out["daily_path_coverage"] = {"goal": f"95 % coverage, {where}", "source": d["source"],
                                  "cells": cover_cells, "met": _verdict(cover_cells)}  # fmt: skip
    share, valid = d["min_valid_fraction"], m.get("daily_path_valid") or {}
    valid_cells = []
    for target in d["targets"]:
        valid_cells.append(_valid_cell(target, (valid.get(target) or {}).get("valid"), share))
    out["daily_path_valid"] = {
        "goal": f"share of rows the deployed estimator flags valid, {where}",
        "source": d["source"], "cells": valid_cells, "met": _verdict(valid_cells),
    }  # fmt: skip
    reasons: dict[str, int] = {}
    for fig in valid.values():
        for kind, n in (fig.get("invalid_reasons") or {}).items():
            reasons[kind] = reasons.get(kind, 0) + n
    if reasons:
        out["daily_path_valid"]["note"] = "invalid rows (summed over targets) by reason: " + (
            "; ".join(f"{k} ({n})" for k, n in sorted(reasons.items(), key=lambda kv: -kv[1]))
        )
    for key in ("daily_path_rmse", "daily_path_coverage", "daily_path_valid"):
        if no_data:
            out[key]["note"] = no_data
    out.update(touch_checks(m.get("touch") or {}, goals["touch"]))
    band = goals["coverage"]["coverage_95"]
    cells = []
    for target, kinds in m["methods"]["model"].items():
        for kind, fig in kinds.items():
            ref = "truth" if "truth" in fig else "labels"
            cov = fig[ref].get("coverage_95")
            cells.append(_cell(f"{target}/{kind}", cov, f"{band[0]:.2f}-{band[1]:.2f}", "",
                               _in(band, cov)))  # fmt: skip
    out["coverage_95"] = {"goal": "95 % coverage of the uncalibrated model's interval, every "
                          "target and protocol (truth inside it)", "source":
                          goals["coverage"]["source"], "band": band, "cells": cells,
                          "met": _verdict(cells)}  # fmt: skip
    b = goals["baselines"]
    target, cells = b["target"], []
    for kind in b["protocols"]:
        rows = {
            name: fig[target][kind]["labels"]["rmse"]
            for name, fig in m["methods"].items()
            if target in fig and kind in fig[target]
        }
        mine = rows.pop("model", None)
        if mine is None or not rows:
            continue
        best = min(rows, key=lambda k: rows[k])
        cell = _cell(kind, mine, f"< {best} {rows[best]:.2f}", unit_of(target), mine < rows[best])
        cell.update(best_baseline=best, best_rmse=rows[best])
        cells.append(cell)
    out["beats_baselines"] = {"goal": f"fibercal's {target} RMSE vs labels below every "
                              "baseline's", "source": b["source"], "cells": cells,
                              "met": _verdict(cells)}  # fmt: skip
    if not cells:
        out["beats_baselines"]["note"] = "no baseline scored: nothing measured"
    t = goals["thesis_unseen"]
    unseen = ((m.get("thesis_protocols") or {}).get("unseen_session") or {}).get("after_routine")
    cells = []
    for mode in t["modes"]:
        if not unseen or mode not in unseen["fibercal"]:
            cells.append(_cell(mode, None, f"<= {t['max_ratio']:g}", "", None))
            continue
        ratio = unseen["fibercal"][mode]["rmse_labels"] / unseen["recipe"]["rmse_labels"]
        cell = _cell(mode, ratio, f"<= {t['max_ratio']:g}", "", ratio <= t["max_ratio"])
        cell.update(fibercal=unseen["fibercal"][mode]["rmse_labels"],
                    recipe=unseen["recipe"]["rmse_labels"])  # fmt: skip
        cells.append(cell)
    goal = "fibercal as deployed over the thesis recipe, unseen session, the same rows after "
    goal += "the routine, RMSE vs labels"
    out["thesis_unseen"] = {"goal": goal, "source": t["source"], "cells": cells,
                            "met": _verdict(cells)}  # fmt: skip
    if not unseen:
        out["thesis_unseen"]["note"] = "no thesis recipe or no routine: nothing measured"
    return out


def touch_checks(touch: dict[str, Any], t: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The touch goals on the ``touch`` figures of ``metrics.json``
    (:func:`pipeline.evaluate.touch.touch_metrics`): RMSE, coverage and valid share of every
    angle target calibrated by touch."""
    figs = {k: v.get("touch") or {} for k, v in (touch.get("targets") or {}).items()}
    lo, hi = t["coverage_95"]
    rmse, cover, valid = [], [], []
    for target in ANGLE_TARGETS:
        fig = figs.get(target, {})
        limit = t["max_total_rmse_deg"] if target == "theta_total_deg" else t["max_joint_rmse_deg"]
        r = fig.get("rmse_truth")
        rmse.append(_cell(target, r, f"<= {limit:g}", "deg", r is not None and r <= limit))
        c = fig.get("coverage")
        cover.append(_cell(target, c, f"{lo:.2f}-{hi:.2f}", "", _in([lo, hi], c)))
        valid.append(_valid_cell(target, fig.get("valid"), t["min_valid_fraction"]))
    where = "an unseen session after a touch routine of its mounting, vs truth after its routine"
    out = {
        "touch_rmse": {"goal": f"RMSE, {where}", "cells": rmse},
        "touch_coverage": {"goal": f"95 % coverage, {where}", "cells": cover},
        "touch_valid": {"goal": f"share of rows flagged valid, {where}", "cells": valid},
    }
    notes = []
    if not touch.get("sessions"):
        notes.append("no unseen session had a usable touch recording: nothing measured")
    if touch.get("refused"):
        notes.append("refused: " + "; ".join(touch["refused"].values()))
    for rec in out.values():
        rec.update(source=t["source"], met=_verdict(rec["cells"]))
        if notes:
            rec["note"] = "; ".join(notes)
    return out


def first_design_ratios(m: dict[str, Any], goals: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The first design targets as context: the uncalibrated model's total-angle RMSE over the
    thesis recipe's per protocol and reference, beside the ratio once aimed at."""
    out = {}
    model, thesis = m["methods"]["model"], m["methods"].get("thesis", {})
    t = "theta_total_deg"
    for kind, aimed in goals["first_design_targets"].items():
        for ref in ("labels", "truth"):
            try:
                mine, theirs = model[t][kind][ref]["rmse"], thesis[t][kind][ref]["rmse"]
            except KeyError:
                continue
            out[f"{kind}_vs_{ref}"] = {"model": mine, "thesis": theirs, "ratio": mine / theirs,
                                       "aimed_at": float(aimed)}  # fmt: skip
    return out


def losses(m: dict[str, Any]) -> list[dict[str, Any]]:
    """Every place fibercal is worse than another method, from the figures of ``m``: per
    target, protocol and reference, each baseline with a lower RMSE than the model's; and on
    each thesis protocol, each fibercal mode above the thesis recipe on the same rows."""
    out = []
    methods = m["methods"]
    for target, kinds in methods["model"].items():
        for kind, fig in kinds.items():
            for ref in ("labels", "truth"):
                mine = (fig.get(ref) or {}).get("rmse")
                if mine is None or not np.isfinite(mine):
                    continue
                for name, other in methods.items():
                    theirs = (((other.get(target) or {}).get(kind) or {}).get(ref) or {}).get(
                        "rmse"
                    )
                    if name != "model" and theirs is not None and theirs < mine:
                        out.append({"where": kind, "target": target, "ref": ref, "fibercal":
                                    "uncalibrated", "rmse": mine, "to": name, "their_rmse":
                                    theirs, "unit": unit_of(target)})  # fmt: skip
    for key, rec in (m.get("thesis_protocols") or {}).items():
        after = rec.get("after_routine")
        if not after:
            continue
        for ref in ("labels", "truth"):
            theirs = after["recipe"].get(f"rmse_{ref}")
            for mode, fig in after["fibercal"].items():
                mine = fig.get(f"rmse_{ref}")
                if mine is not None and theirs is not None and mine > theirs:
                    out.append({"where": key, "target": "theta_total_deg", "ref": ref,
                                "fibercal": mode, "rmse": mine, "to": "thesis recipe",
                                "their_rmse": theirs, "unit": "deg"})  # fmt: skip
    return out
