"""The control stage through the real Hydra composition: controller=<name> -> metrics + plot."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from omegaconf import DictConfig

from pipeline.config import ConfigError, compose, validate_config
from pipeline.control import available_controllers, format_summary, run

#: A short run of the thesis's computed-torque trajectory: settle, then most of the move.
SHORT = ["controller.params.duration_s=0.8"]


def _compose(tmp_path: Path, *overrides: str) -> DictConfig:
    return compose([f"paths.reports={tmp_path / 'reports'}", *overrides])


def test_computed_torque_runs_and_writes_its_report(tmp_path: Path) -> None:
    summary = run(_compose(tmp_path, "controller=computed_torque", *SHORT))
    out = tmp_path / "reports" / "control" / "computed_torque"
    written = json.loads((out / "metrics.json").read_text())
    assert written["controller"] == "computed_torque" and written["stopped_reason"] is None
    assert written["metrics"] == summary["metrics"]
    assert 0.0 < written["metrics"]["max_error_deg"] < 0.1
    assert written["metrics"]["duration_s"] == pytest.approx(0.8)
    png = (out / "traces.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert "max_error_deg" in format_summary(summary)


def test_stopped_run_is_written_with_its_reason(tmp_path: Path) -> None:
    summary = run(
        _compose(
            tmp_path,
            "controller=computed_torque",
            *SHORT,
            "controller.params.feedback_fault={kind:stale,start_s:0.4}",
        )
    )
    out = tmp_path / "reports" / "control" / "computed_torque"
    written = json.loads((out / "metrics.json").read_text())
    assert "stale input" in written["stopped_reason"]
    assert written["stopped_reason"] == summary["stopped_reason"]
    assert (out / "traces.png").is_file()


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
