"""The control stage through the real Hydra composition: controller=<name> -> metrics + plot."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from omegaconf import DictConfig

from pipeline.config import ConfigError, compose, validate_config
from pipeline.control import available_controllers, format_summary, run

#: A short run of the thesis's computed-torque trajectory: settle, then most of the move.
SHORT = ["controller.params.duration_s=0.8"]


def _compose(tmp_path: Path, *overrides: str) -> DictConfig:
    return compose([f"paths.reports={tmp_path / 'reports'}", *overrides])


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """One short computed-torque run (its reports folder and summary): copy before writing."""
    root = tmp_path_factory.mktemp("control")
    return root / "reports", run(_compose(root, "controller=computed_torque", *SHORT))


def test_computed_torque_runs_and_writes_its_report(short_run) -> None:
    reports, summary = short_run
    out = reports / "control" / "computed_torque"
    written = json.loads((out / "metrics.json").read_text())
    assert written["controller"] == "computed_torque" and written["stopped_reason"] is None
    assert written["metrics"] == summary["metrics"]
    assert 0.0 < written["metrics"]["max_error_deg"] < 0.1
    assert written["metrics"]["duration_s"] == pytest.approx(0.8)
    png = (out / "traces.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert "max_error_deg" in format_summary(summary)


def test_controller_group_is_optional_and_typed() -> None:
    assert validate_config(compose()).controller is None
    cfg = validate_config(compose(["controller=task_space"]))
    assert cfg.controller is not None and cfg.controller.module == "chain.task_space"
    assert cfg.controller.params["surface_p"] == [-13.7, 0.003053, 0.072]
    assert {"computed_torque", "task_space"} <= set(available_controllers())


def test_no_controller_chosen_lists_the_choices(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"controller=<name> \(available: .*computed_torque"):
        run(_compose(tmp_path))


def test_missing_module_is_named(tmp_path: Path) -> None:
    cfg = _compose(tmp_path, "controller=computed_torque", "controller.module=no_such_loop")
    with pytest.raises(
        ConfigError, match=r"'computed_torque': no module rig\.controllers\.no_such"
    ):
        run(cfg)


def test_module_without_run_closed_loop_is_named(tmp_path: Path) -> None:
    cfg = _compose(tmp_path, "controller=computed_torque", "controller.module=safety")
    with pytest.raises(ConfigError, match=r"rig\.controllers\.safety has no run_closed_loop"):
        run(cfg)


def test_bad_module_name_fails_validation() -> None:
    with pytest.raises(ConfigError, match=r"controller\.module: must be a module name"):
        validate_config(compose(["controller=computed_torque", "controller.module=a-b"]))


# -- the report: metrics defined with their units, setpoints, models, the estimator's error ----
def _rows(report: str, heading: str) -> list[list[str]]:
    """The table rows under ``## heading`` of a report, cells stripped."""
    part = report.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in part.splitlines() if r.startswith("| ") and not r.startswith("|---")]
    return [[c.strip() for c in r.strip("|").split("|")] for r in rows[1:]]


def test_the_report_defines_every_metric_with_its_unit(tmp_path: Path) -> None:
    summary = run(_compose(tmp_path, "controller=computed_torque", *SHORT))
    report = (tmp_path / "reports" / "control" / "computed_torque" / "report.md").read_text()
    metrics = {r[0].strip("`"): r for r in _rows(report, "Metrics")}
    assert set(metrics) == set(summary["metrics"])
    assert all(r[2] != "?" and r[3] != "not defined" for r in metrics.values()), metrics
    assert metrics["max_error_deg"][2] == "deg"
    assert float(metrics["max_error_deg"][1]) == pytest.approx(summary["metrics"]["max_error_deg"])
    setpoints = {r[0].strip("`"): r for r in _rows(report, "Setpoints")}
    assert setpoints["end_deg"][1:] == ["[0.0, 10.0, 10.0, 0.0]", "deg"]
    assert "The controller runs on no model." in report


def test_every_documented_metric_is_in_controllers_md() -> None:
    from pipeline.control import METRICS

    doc = (Path(__file__).resolve().parents[3] / "docs" / "controllers.md").read_text()
    table = doc.split("## The report and its metrics", 1)[1]
    for pattern, unit, _ in METRICS:
        units = sorted(set(unit.values())) if isinstance(unit, dict) else [unit]
        row = next((r for r in table.splitlines() if r.startswith(f"| `{pattern}` |")), None)
        assert row is not None, pattern
        assert row.split("|")[2].strip() == " or ".join(units), row


def test_a_rerun_is_refused_without_overwrite_before_it_runs(short_run, tmp_path: Path) -> None:
    shutil.copytree(short_run[0], tmp_path / "reports")
    out = tmp_path / "reports" / "control" / "computed_torque"
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    faulty = "controller.params.feedback_fault={kind:stale,start_s:0.4}"
    with pytest.raises(FileExistsError, match=r"computed_torque: an earlier run .*overwrite=true"):
        run(_compose(tmp_path, "controller=computed_torque", *SHORT, faulty))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    summary = run(
        _compose(tmp_path, "controller=computed_torque", *SHORT, faulty, "overwrite=true")
    )
    # The stale input stops the run, and the stopped run is written with its reason.
    written = json.loads((out / "metrics.json").read_text())
    assert "stale input" in written["stopped_reason"]
    assert written["stopped_reason"] == summary["stopped_reason"]
    assert "stale input" in (out / "report.md").read_text() and (out / "traces.png").is_file()
    # No temporary left, and the lock file removed by its holder as it let go.
    assert sorted(p.name for p in out.parent.iterdir()) == ["computed_torque"]


#: A short staircase: these tests need a loop on a model, not a good figure.
POSTURE = [
    "controller=posture", "controller.params.setpoints_deg=[40.0]", "controller.params.hold_s=1.5",
    "controller.params.settle_s=0.5", "controller.params.rest_s=0.5", "rig.seed=3",
]  # fmt: skip


@pytest.fixture(scope="module")
def session_models(short_sweep_models: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared small total-angle model, copied, and its calibration to session ``fresh``
    (a stand-in fit: the routine's numbers do not matter to the wiring)."""
    from pipeline.calibrate import write_adapted
    from tests.helpers.publish_child import standin_fit

    models = tmp_path_factory.mktemp("control-models") / "models"
    shutil.copytree(short_sweep_models, models)
    write_adapted(models / "theta_total_deg" / "v1", "fresh", "camera", standin_fit(), {"rows": 0})
    return models


def test_a_session_runs_on_its_calibrated_models_and_the_report_says_which(
    tmp_path: Path, session_models: Path
) -> None:
    from rig.estimator.artifact import sha256_file

    args = [*POSTURE, f"paths.models={session_models}", "session=fresh", "labels=camera"]
    summary = run(_compose(tmp_path, *args))
    folder = session_models / "theta_total_deg" / "v1-fresh-camera"
    model = summary["models"]["theta_total_deg"]
    assert (model["path"], model["session"], model["labels"]) == (str(folder), "fresh", "camera")
    assert model["manifest_sha256"] == sha256_file(folder / "manifest.json")
    assert summary["calibration"] == {"total": "calibrated"}
    report = (tmp_path / "reports" / "control" / "posture" / "report.md").read_text()
    (row,) = _rows(report, "Models")
    assert row[:2] == ["theta_total_deg", "v1-fresh-camera"] and row[4:7] == [
        "fresh", "camera", "calibrated",
    ]  # fmt: skip
    assert row[3] == f"`{model['manifest_sha256']}`"
    # The estimator's own error against the twin's truth, two code paths: the controller's
    # metric and the runner's from the traces.
    (err,) = _rows(report, "The estimator's own error")
    assert err[0] == "total_deg" and err[1].endswith(" deg")
    rmse = summary["estimator_error"]["total_deg"]["rmse"]
    assert rmse == pytest.approx(summary["metrics"]["estimator_rmse_deg"], rel=1e-9)
    assert 0.0 < rmse < 20.0 and summary["estimator_error"]["total_deg"]["samples"] > 50
    assert {r[0].strip("`"): r[1] for r in _rows(report, "Setpoints")}["setpoints_deg"] == "[40.0]"


def test_session_errors_are_one_line_naming_it(tmp_path: Path, session_models: Path) -> None:
    with pytest.raises(ConfigError, match=r"'computed_torque' runs on no model: session=fresh"):
        run(_compose(tmp_path, "controller=computed_torque", *SHORT, "session=fresh"))
    with pytest.raises(ValueError, match="nowhere"):
        run(_compose(tmp_path, *POSTURE, f"paths.models={session_models}", "session=nowhere"))
    assert not (tmp_path / "reports" / "control" / "posture").exists()


def test_a_second_run_of_the_controller_is_refused_while_one_writes(tmp_path: Path) -> None:
    from pipeline.control import ControlBusy
    from pipeline.files import exclusive_lock

    lock = tmp_path / "reports" / "control" / ".computed_torque.lock"
    # The holder: this process, as a running control holds it (flock is per open file, so a
    # second open of it here is refused like another process's).
    with (
        exclusive_lock(lock, RuntimeError),
        pytest.raises(ControlBusy, match=rf"computed_torque is being run \(pid {os.getpid()}\)"),
    ):
        run(_compose(tmp_path, "controller=computed_torque", *SHORT))
    assert not (tmp_path / "reports" / "control" / "computed_torque").exists()


@pytest.mark.parametrize(
    "overrides",
    [
        ["controller=grasp_table3", "controller.params.duration_s=2.0"],
        ["controller=attenuation", "controller.params.targets=[0.1]",
         "controller.params.hold_s=1.0", "controller.params.settle_s=0.5",
         "controller.params.rest_s=0.5"],
    ],
)  # fmt: skip
def test_the_other_families_metrics_are_defined(tmp_path: Path, overrides: list[str]) -> None:
    from pipeline.control import metric_definition

    summary = run(_compose(tmp_path, *overrides))
    assert summary["metrics"]
    assert [k for k in summary["metrics"] if metric_definition(k, summary["params"]) is None] == []
