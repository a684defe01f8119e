"""The evaluation report against the goals that stand: its checks, its losses in words, fibercal
as deployed beside the thesis recipe, and no figure in it that metrics.json does not hold."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline import evaluate
from pipeline.config import compose, validate_config
from pipeline.evaluate.goals import GOALS_PATH, GoalsError, load_goals
from pipeline.evaluate.report import loss_sentences, none_repeats, render_markdown
from pipeline.run_all import TOUCH_ROUTINE
from rig.estimator.session_calibration import INTERVAL_MODES

#: Cheap baselines: the recipe (few epochs) and two without a costly fit.
CHEAP = [
    "evaluate.baselines=[thesis,linear,kinematics]",
    "evaluate.thesis_epochs=5",
    "evaluate.n_jobs=1",
    "evaluate.plots=false",
    "evaluate.cache=false",
    "train.progress=false",
]


#: A touch routine of two postures: the rest and one flexed touch (the shortest that updates).
TOUCH = [*TOUCH_ROUTINE, "protocol.touch_total_deg=[0,75]"]


def write_touch_recording(root: Path, seed: int, session: str) -> Path:
    """Session ``session``'s mounting (twin seed ``seed``) recorded again holding only the touch
    routine, where evaluate looks for it under ``root`` (``paths.routines``)."""
    from pipeline.dataset import processed_path, write_processed
    from pipeline.dataset.twin import twin_session
    from pipeline.files import touch_recording

    name = touch_recording(session)
    out = processed_path(root / "processed", name)
    return write_processed(twin_session(seed, "sweep", session=name, overrides=TOUCH), out)


@pytest.fixture(scope="module")
def report(shared_deployed, tmp_path_factory) -> dict[str, Any]:
    """``make evaluate`` on the shared run of three twin sessions that began with the routine
    (leave-one-session-out; every angle target), the first one's mounting with a touch
    recording."""
    root = tmp_path_factory.mktemp("report")
    shutil.copytree(shared_deployed["root"] / "outputs" / "cal", root / "outputs" / "cal")
    write_touch_recording(root / "routines", 1, "twin-s1")
    over = [f"paths.outputs={root / 'outputs'}", f"paths.reports={root / 'reports'}", "run=cal",
            f"paths.routines={root / 'routines'}"]  # fmt: skip
    metrics = evaluate.run(compose([*over, *CHEAP]))
    rep = root / "reports" / "cal"
    return {"metrics": json.loads((rep / "metrics.json").read_text()), "summary": metrics,
            "text": (rep / "report.md").read_text(), "run": root / "outputs" / "cal",
            "routines": root / "routines"}  # fmt: skip


def _numbers(node: Any) -> list[float]:
    if isinstance(node, dict):
        return [x for k, v in node.items() for x in [*_numbers(k), *_numbers(v)]]
    if isinstance(node, list):
        return [x for v in node for x in _numbers(v)]
    if isinstance(node, bool) or node is None:
        return []
    if isinstance(node, int | float):
        return [float(node)]
    if isinstance(node, str):
        try:
            return [float(node)]
        except ValueError:
            return []
    return []


def test_every_figure_in_the_report_is_one_of_metrics_json(report) -> None:
    text, m = report["text"], report["metrics"]
    shown = {f"{x:.{nd}f}" for x in _numbers(m) for nd in range(5)} | {
        f"{x:g}" for x in _numbers(m)
    }
    # Every decimal figure of the report (sessions and files carry none).
    figures = re.findall(r"(?<![\w.])-?\d+\.\d+(?![\w.])", text)
    assert len(figures) > 40
    typed = sorted({f for f in figures if f not in shown})
    assert not typed, f"figures in report.md that metrics.json does not hold: {typed}"


def test_fibercal_as_deployed_is_beside_the_recipe_on_the_three_protocols(report) -> None:
    sp = report["metrics"]["thesis_protocols"]
    assert set(sp) == {"one_session", "three_sessions", "unseen_session"}
    for rec in sp.values():
        after = rec["after_routine"]
        # Every mode the session calibration knows, uncalibrated first: a new one is an entry.
        assert list(after["fibercal"]) == list(INTERVAL_MODES)
        assert after["recipe"]["rmse_labels"] > 0
    # On an unseen session the deployed figures are the training's own new-session figures,
    # made from the fold's predictions there and from its saved network here.
    unseen = sp["unseen_session"]["after_routine"]["per"]
    for session, got in unseen.items():
        record = json.loads((report["run"] / "folds" / f"loso-{session}" /
                             "theta_total_deg.json").read_text())  # fmt: skip
        for mode, want in record["new_session"].items():
            for key in ("rmse_truth", "rmse_labels", "coverage"):
                assert got["fibercal"][mode][key] == pytest.approx(want[key], rel=1e-6, abs=1e-9)
    # The camera routine helps on a session the model never saw (a twin mounting differs).
    fc = sp["unseen_session"]["after_routine"]["fibercal"]
    assert fc["camera"]["rmse_truth"] < fc["uncalibrated"]["rmse_truth"]
    text = report["text"]
    assert "| protocol | recipe | " + " | ".join(f"fibercal {x}" for x in INTERVAL_MODES) in text
    assert "Two figures of the recipe on a random 70/30 split" not in text  # loso only: one


def test_every_check_is_a_goal_of_the_config_with_each_cell_marked(report) -> None:
    m, text = report["metrics"], report["text"]
    goals = load_goals()
    assert m["goals"] == goals
    checks = m["checks"]
    assert set(checks) == {"daily_path_rmse", "daily_path_coverage", "daily_path_valid",
                           "touch_rmse", "touch_coverage", "touch_valid", "coverage_95",
                           "beats_baselines", "thesis_unseen"}  # fmt: skip
    limit = goals["daily_path"]["max_rmse_deg"]
    cells = {c["name"]: c for c in checks["daily_path_rmse"]["cells"]}
    assert list(cells) == goals["daily_path"]["targets"]
    for target, cell in cells.items():
        ns = m["new_session"].get(target)
        if ns is None:  # not a target of this run: not measured, not failed
            assert cell["value"] is None and cell["met"] is None
        else:
            assert cell["value"] == ns["camera"]["rmse_truth"]
            assert cell["met"] == (cell["value"] <= limit) and cell["goal"] == f"<= {limit:g}"
    lo, hi = goals["coverage"]["coverage_95"]
    for cell in checks["coverage_95"]["cells"]:
        assert cell["met"] == (lo <= cell["value"] <= hi)
    share = goals["daily_path"]["min_valid_fraction"]
    for cell in checks["daily_path_valid"]["cells"]:
        fig = m["daily_path_valid"].get(cell["name"])
        if fig is None:  # not a target of this run
            assert cell["value"] is None and cell["met"] is None
        else:  # the deployed estimator on the rows the RMSE is scored on
            assert cell["value"] == pytest.approx(100 * fig["valid"]) and cell["unit"] == "%"
            assert cell["met"] == (fig["valid"] >= share)
            assert fig["rows"] == m["new_session"][cell["name"]]["camera"]["n"]
    # Each cell is a row of the report with its verdict; the summary prints every check.
    for key, c in checks.items():
        for cell in c["cells"]:
            verdict = "not measured" if cell["met"] is None else "met" if cell["met"] else "NOT met"
            row = [r for r in text.splitlines() if r.startswith(f"| `{key}` | {cell['name']} |")]
            assert len(row) == 1 and row[0].endswith(f"{verdict}** |" if verdict == "NOT met"
                                                     else f"{verdict} |")  # fmt: skip
    summary = evaluate.format_summary(report["summary"])
    for key, c in checks.items():
        line = next(x for x in summary.splitlines() if x.startswith(f"  check {key}:"))
        assert ("NOT met" in line) == any(cell["met"] is False for cell in c["cells"])
    # The first design targets are context, not checks.
    assert "first_design_targets" in m and "Context, not checks" in text


def test_every_loss_to_a_baseline_is_said_and_only_those(report) -> None:
    m, text = report["metrics"], report["text"]
    want = set()
    for target, kinds in m["methods"]["model"].items():
        for kind, fig in kinds.items():
            for ref in ("labels", "truth"):
                for name, other in m["methods"].items():
                    theirs = other.get(target, {}).get(kind, {}).get(ref, {}).get("rmse")
                    if name != "model" and theirs is not None and theirs < fig[ref]["rmse"]:
                        want.add((kind, target, ref, name))
    got = {(x["where"], x["target"], x["ref"], x["to"]) for x in m["losses"]}
    assert {g for g in got if g[3] != "thesis recipe"} == want
    for sentence in loss_sentences(m):
        assert f"- {sentence}" in text
    assert ("## Where fibercal loses" in text) and (bool(m["losses"]) != ("Nowhere" in text))


def test_the_none_rows_are_shown_once_only_when_they_repeat() -> None:
    fig = {"rmse_truth": 1.25, "coverage": 0.93, "rmse_labels": 1.5, "n": 10}
    other = {**fig, "rmse_truth": 0.75}
    rl = {"sessions": ["twin-s1"], "lengths_s": [5.0, 10.0],
          "targets": {"theta_total_deg": {"camera": {"5": other, "10": fig},
                                          "none": {"5": fig, "10": dict(fig)}}},
          "spread_over_lengths": {"theta_total_deg": {"none": {"rmse_truth": 0.0}}}}  # fmt: skip
    assert none_repeats(rl)
    m = {"run": "r", "sessions": ["twin-s1"], "targets": [], "methods": {"model": {}},
         "thesis_protocols": {}, "checks": {}, "label_error": {}, "excluded_label": {},
         "baseline_notes": {}, "routine_length": rl}  # fmt: skip
    text = render_markdown(m)
    assert "`none` is shown once" in text
    assert [r.split(" | ")[:2] for r in text.splitlines() if "| none |" in r] == [["| any", "none"]]
    rl["targets"]["theta_total_deg"]["none"]["10"] = other  # a none that moved with the length
    assert not none_repeats(rl)
    text = render_markdown(m)
    assert "shown once" not in text and len([r for r in text.splitlines() if "| none |" in r]) == 2


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda g: g["daily_path"].update(coverage_95=[0.98, 0.90]), "daily_path.coverage_95"),
        (lambda g: g["daily_path"].update(max_rmse_deg=-0.5), "daily_path.max_rmse_deg"),
        (lambda g: g["thesis_unseen"].update(max_ratio="half"), "thesis_unseen.max_ratio"),
        (lambda g: g.pop("coverage"), "needs exactly the sections"),
        (lambda g: g["daily_path"].update(mode="kinect"), "daily_path.mode"),
        (lambda g: g["daily_path"].update(min_valid_fraction=1.5), "daily_path.min_valid"),
        (lambda g: g["baselines"].update(protocols=["random", "leaky"]), "baselines.protocols"),
    ],
)
def test_a_wrong_goal_is_refused_with_its_key(tmp_path: Path, edit, key) -> None:
    import yaml

    goals = yaml.safe_load(GOALS_PATH.read_text())
    edit(goals)
    path = tmp_path / "goals.yaml"
    path.write_text(yaml.safe_dump(goals))
    with pytest.raises(GoalsError, match=re.escape(f"{path}: {key}")):
        load_goals(path)


def test_a_run_with_no_routine_and_no_baseline_says_what_was_not_measured() -> None:
    from pipeline.evaluate.goals import build_checks
    from pipeline.evaluate.report import format_summary

    fig = {
        "labels": {"rmse": 2.5, "coverage_95": 0.99},
        "truth": {"rmse": 2.4, "coverage_95": 0.95},
    }
    m = {"run": "r", "methods": {"model": {"theta_total_deg": {"random": fig}}},
         "thesis_protocols": {}, "timing_s": {"evaluate": 1.0}}  # fmt: skip
    m["checks"] = build_checks(m, load_goals())
    assert [c["met"] for c in m["checks"]["daily_path_rmse"]["cells"]] == [None] * 4
    assert m["checks"]["coverage_95"]["met"] is True  # the truth's 0.95, not the labels' 0.99
    summary = format_summary(m)
    assert "check beats_baselines: no baseline scored: nothing measured" in summary
    assert "check daily_path_rmse: not measured" in summary and "NOT met" not in summary


def test_the_valid_share_is_the_calibrated_estimators_and_catches_an_extrapolation(
    report, shared_deployed
) -> None:
    """The check's share is what the estimator export writes flags, calibrated on the routine;
    a row whose flexor stretch is past the training range and the routine's by more than the
    margin is invalid with the reason, a row moved inside the range is not."""
    from pipeline.evaluate.deployed import deployed_validity, fold_estimator, routine_mask
    from pipeline.folds import Fold

    cfg = validate_config(compose([f"paths.outputs={report['run'].parent}", "run=cal"]))
    info, df = evaluate.load_run_data(report["run"], cfg)
    folds = [f for f in evaluate.run_folds(info, df) if f.name.startswith("loso-")][:1]
    target = "theta_total_deg"
    got = deployed_validity(report["run"], info, df, folds, [target], "camera", cfg.export)
    assert (
        got[target]["valid"]
        == report["metrics"]["daily_path_valid"][target]["sessions"][folds[0].name]
    )
    est = fold_estimator(report["run"], info, folds[0].name, target, cfg.export)
    j = est.inputs.index("flexor_stretch_mm")
    lo, hi = est.artifact.train_min[j], est.artifact.train_max[j]
    rows = df.iloc[folds[0].test].reset_index(drop=True)
    later = np.flatnonzero(~routine_mask(rows))
    far, inside = later[: len(later) // 4], later[len(later) // 4 :]
    # 4 margins past the range the calibrated version was checked on: training's and the
    # routine's labelled rows' together (every routine row's, to be sure).
    top = max(hi, float(rows.loc[routine_mask(rows), "flexor_stretch_mm"].max()))
    rows.loc[far, "flexor_stretch_mm"] = top + 0.2 * (hi - lo)
    rows.loc[inside, "flexor_stretch_mm"] = rows.loc[inside, "flexor_stretch_mm"].clip(lo, hi)
    moved = [Fold(folds[0].name, np.array([], int), np.arange(len(rows)))]
    fig = deployed_validity(report["run"], info, rows, moved, [target], "camera", cfg.export)
    reasons = fig[target]["invalid_reasons"]
    stretch = "out of training range: flexor_stretch_mm"
    assert sum(n for k, n in reasons.items() if k.startswith(stretch)) == len(far)
    assert sum(reasons.values()) == len(far)
    assert fig[target]["rows"] == len(later)


def test_the_checks_estimator_is_the_one_export_writes(report, shared_deployed) -> None:
    """The deploy fold built in memory as the check builds each unseen session's model gives
    the exported version's estimates and flags on a fresh session, before and after the same
    routine fit."""
    from pipeline.calibrate import estimate_rows, fit_target
    from pipeline.dataset import processed_path, read_processed
    from pipeline.evaluate.deployed import fold_estimator, routine_mask
    from rig.estimator import LiveEstimator
    from rig.estimator.session_calibration import SessionFit

    cfg = validate_config(compose([]))
    info = json.loads((report["run"] / "run.json").read_text())
    fresh = read_processed(processed_path(shared_deployed["new"], "fresh"))
    routine = fresh[routine_mask(fresh)].reset_index(drop=True)
    for target in ("theta_total_deg", "theta_pip_deg"):
        built = fold_estimator(report["run"], info, "deploy", target, cfg.export)
        shipped = LiveEstimator.load(shared_deployed["models"] / target / "latest")
        fit = fit_target(shipped, routine, "camera")[0]
        assert fit_target(built, routine, "camera")[0] == fit
        for step in ("base", "calibrated"):
            if step == "calibrated":
                built.adapt(SessionFit.from_json(fit))
                shipped.adapt(SessionFit.from_json(fit))
            a, b = estimate_rows(built, fresh), estimate_rows(shipped, fresh)
            assert np.array_equal(np.asarray(a.valid), np.asarray(b.valid)), step
            np.testing.assert_allclose(np.asarray(a.value), np.asarray(b.value), atol=1e-9)


def test_touch_is_scored_beside_every_mode_on_the_same_rows(report) -> None:
    """The session with a touch recording is calibrated by touch; its other modes, from the
    estimators as export writes them, are the training's own new-session figures (made from
    the fold's predictions); the touch checks hold the touch figures, each cell marked."""
    from pipeline.evaluate.touch import MODES

    m, text = report["metrics"], report["text"]
    touch = m["touch"]
    assert touch["sessions"] == ["twin-s1"] and touch["refused"] == {}
    assert len(touch["mountings"]["twin-s1"]["contacts_mm"]) == 2
    ns_fold = "loso-twin-s1"
    for target, by_mode in touch["targets"].items():
        assert list(by_mode) == list(MODES)
        for mode in ("uncalibrated", "none", "camera"):
            want = m["new_session"][target][mode]["sessions"][ns_fold]
            got = by_mode[mode]
            assert got["n"] == want["n"]
            assert got["rmse_truth"] == pytest.approx(want["rmse_truth"], rel=1e-6)
            # The estimator widens its interval past the training range, where the training's
            # figures do not: a few rows more covered (this small run's unloading never turns
            # the direction fully round, the fresh session's does).
            assert want["coverage"] - 0.002 <= got["coverage"] <= want["coverage"] + 0.02
        # The touches move the estimate: not the uncalibrated figure, not a camera one.
        fig = by_mode["touch"]
        assert fig["n"] == by_mode["uncalibrated"]["n"] and 0 < fig["valid"] <= 1
        assert fig["rmse_truth"] != pytest.approx(by_mode["uncalibrated"]["rmse_truth"], rel=1e-3)
    goals = load_goals()["touch"]
    cells = {c["name"]: c for c in m["checks"]["touch_rmse"]["cells"]}
    for target, cell in cells.items():
        limit = goals["max_total_rmse_deg" if target == "theta_total_deg" else "max_joint_rmse_deg"]
        assert cell["value"] == touch["targets"][target]["touch"]["rmse_truth"]
        assert cell["met"] == (cell["value"] <= limit)
    assert "## Calibration by touch (held-out sessions, no camera)" in text
    assert "| target | " + " | ".join(MODES) + " |" in text


def test_a_touch_recording_that_cannot_be_used_is_refused_in_one_line(report, tmp_path) -> None:
    """A touch routine cut short is refused naming the session; nothing of it is scored, and
    the checks say why nothing was measured. A touch recording newer than the report makes
    evaluate stale."""
    from pipeline.dataset import read_processed, write_processed
    from pipeline.evaluate.goals import touch_checks
    from pipeline.evaluate.touch import touch_file, touch_metrics

    cfg = validate_config(compose([f"paths.outputs={report['run'].parent}", "run=cal",
                                   f"paths.routines={tmp_path}"]))  # fmt: skip
    src = read_processed(touch_file(validate_config(compose([
        f"paths.routines={report['routines']}"])), "twin-s1"))  # fmt: skip
    cut = src[src["t_s"] < src.loc[src["phase"] == "touch[1]", "t_s"].median()]
    write_processed(cut.reset_index(drop=True), touch_file(cfg, "twin-s1"))
    info, df = evaluate.load_run_data(report["run"], cfg)
    folds = evaluate.run_folds(info, df)
    got = touch_metrics(cfg, report["run"], info, df, folds, list(info["targets"]), cfg.export)
    assert got["sessions"] == [] and list(got["refused"]) == ["twin-s1"]
    assert got["refused"]["twin-s1"].startswith("twin-s1: the touch routine was interrupted")
    checks = touch_checks(got, load_goals()["touch"])
    for c in checks.values():
        assert c["met"] is None and "refused: twin-s1: the touch routine" in c["note"]
    over = [f"paths.outputs={report['run'].parent}", "run=cal",
            f"paths.reports={report['run'].parent.parent / 'reports'}"]  # fmt: skip
    assert not evaluate.needs_run(compose([*over, f"paths.routines={report['routines']}"]))
    assert evaluate.needs_run(compose([*over, f"paths.routines={tmp_path}"]))
