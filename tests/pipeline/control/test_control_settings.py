"""Every controller setting typed and checked before a device starts, through the real Hydra
compose and the control stage's real command-line wrapper.

The posture and force rows name a model that does not exist here: a refusal that names the key
proves the settings were checked before the estimator was loaded or the rig started, and no
report folder is left behind.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline import control
from pipeline.cli import run_cli, user_errors
from pipeline.config import compose, validate_config
from rig.config import ConfigError
from rig.controllers.feedback.loop import EstimatorLoop
from rig.twin import make_twin_rig

#: (controller, overrides, what the one line says after ``controller.params.``).
REFUSED = [
    ("posture", ["rate_hz=-5"], "rate_hz: must be > 0, got -5"),
    ("posture", ["rate_hz=0"], "rate_hz: must be > 0, got 0"),
    ("posture", ["rate_hz=1000"], "rate_hz: must lie in 5-200 Hz"),
    ("posture", ["rate_hz=inf"], "rate_hz: must be a finite number, got inf"),
    ("posture", ["hold_s=abc"], "hold_s: expected a number, got 'abc'"),
    ("posture", ["hold_s=1", "settle_s=2"], "settle_s: 2 s is not below hold_s 1 s"),
    ("posture", ["setpoints_deg=[30,500]"], "setpoints_deg[1]: 500 deg is outside the finger's"),
    ("posture", ["setpoints_deg=[30,abc]"], "setpoints_deg[1]: expected a number, got 'abc'"),
    ("posture", ["setpoints_deg=[]"], "setpoints_deg: at least one setpoint"),
    ("posture", ["calibrate_s=2"], "calibrate_s: 0 (no routine) or at least 5 s"),
    ("posture", ["rest_s=0.01"], "rest_s: the rest must span at least 2 control ticks"),
    ("posture", ["+controller.params.kd=1"], "kd: unknown key"),
    ("force", ["targets=[1,50]"], "targets[1]: 50 N is outside the tip's force range 0 < F <= 3"),
    ("force", ["targets=[-1]"], "targets[0]: -1 N is outside the tip's force range"),
    ("force", ["tare=maybe"], "tare: expected true or false, got 'maybe'"),
    ("force", ["model=null"], "model: missing (mode force needs the force estimator)"),
    ("posture", ["model=123"], "model: expected a string, got 123"),
    ("attenuation", ["targets=[0.1,1.5]"], "targets[1]: 1.5 is not a share of the pre-contact"),
    ("attenuation", ["surface=glass"], "surface: must be one of ['soft', 'hard'], got 'glass'"),
    ("attenuation", ["posture_total_deg=200"], "posture_total_deg: 200 deg is outside"),
    ("attenuation", ["settle_s=0"], "settle_s: the pre-contact reference needs at least 2"),
    ("attenuation", ["mode=grip"], "mode: must be one of ['attenuation', 'force'], got 'grip'"),
    ("computed_torque", ["duration_s=inf"], "duration_s: must be a finite number, got inf"),
    ("computed_torque", ["control_hz=0"], "control_hz: must be > 0, got 0"),
    ("computed_torque", ["end_deg=[0,10,10,200]"], "end_deg[3]: dip at 200 deg is outside"),
    ("task_space", ["period_s=-1"], "period_s: must be > 0, got -1"),
    (
        "computed_torque_tendon",
        ["tendon_tolerance_frac=2"],
        "tendon_tolerance_frac: must be <= 1, got 2",
    ),
    (
        "computed_torque_tendon",
        ["start_total_deg=10"],
        "start_total_deg: at 10 deg the tendons hold the finger at",
    ),
    ("computed_torque_tendon", ["kp_1_s2=0"], "kp_1_s2: must be > 0, got 0"),
    ("grasp_mrac", ["dt_s=-0.001"], "dt_s: must be > 0, got -0.001"),
    ("grasp_mrac", ["duration_s=abc"], "duration_s: expected a number, got 'abc'"),
    (
        "grasp_mrac",
        ["+controller.params.control_hz=5000"],
        "control_hz: 5000 Hz is faster than the physics step",
    ),
    (
        "grasp_mrac",
        ["bottle.initial_distance_mm=60"],
        "bottle.initial_distance_mm: 60 mm is outside",
    ),
    ("grasp_table3", ["watchdog.timeout_s=nan"], "watchdog.timeout_s: must be a finite number"),
]


def _row_id(row: tuple[str, list[str], str]) -> str:
    return f"{row[0]}:{' '.join(row[1])}"


def _args(name: str, overrides: list[str], tmp_path: Path) -> list[str]:
    params = [o if o.startswith("+") else f"controller.params.{o}" for o in overrides]
    return [f"controller={name}", *params, f"paths.reports={tmp_path}", f"paths.models={tmp_path}"]


@pytest.mark.parametrize(("name", "overrides", "message"), REFUSED, ids=map(_row_id, REFUSED))
def test_a_bad_setting_is_one_line_naming_the_key(name, overrides, message, tmp_path, capsys):
    args = _args(name, overrides, tmp_path)
    with pytest.raises(SystemExit) as info:
        run_cli(lambda: user_errors(control.run)(compose(args)), args)
    err = capsys.readouterr().err
    assert info.value.code == 1
    head = f"error: controller {name!r} (configs/controller/{name}.yaml): controller.params."
    assert err.startswith(head + message), err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "control").exists()  # nothing ran, nothing was written


def test_every_shipped_controller_config_passes_its_checks() -> None:
    from rig.controllers import check_params

    rig_cfg = validate_config(compose()).rig
    for name in control.available_controllers():
        ctl = validate_config(compose([f"controller={name}"])).controller
        assert ctl is not None
        assert check_params(ctl.module, ctl.name, ctl.params, rig_cfg) is not None


def test_the_estimator_loop_refuses_a_rate_or_span_that_would_not_end() -> None:
    rig_cfg = validate_config(compose()).rig
    for rate in (-5.0, 0.0, math.inf, math.nan):
        with pytest.raises(ConfigError, match=r"EstimatorLoop\.rate_hz: must be a finite number"):
            EstimatorLoop(rig_cfg, {}, rig=make_twin_rig(rig_cfg), rate_hz=rate)
    loop = EstimatorLoop(rig_cfg, {}, rig=make_twin_rig(rig_cfg))
    try:
        with pytest.raises(ConfigError, match=r"rest_s must be a finite number >= 0, got inf"):
            loop.start(math.inf)
        with pytest.raises(ConfigError, match=r"routine_s must be a finite number >= 0"):
            loop.calibrate(-1.0)
    finally:
        loop.stop()


def test_a_capped_stage_command_is_counted_and_reported(tmp_path: Path) -> None:
    # 90 % of the light lost is far beyond the soft surface's full 4 mm press: the P law runs
    # the stage into its travel limit, and every capped command is counted in the report.
    args = _args(
        "attenuation",
        ["targets=[0.9]", "hold_s=1.0", "settle_s=0.4", "rest_s=0.4", "surface=soft"],
        tmp_path,
    )
    summary = control.run(compose(args))
    written = json.loads((tmp_path / "control" / "attenuation" / "metrics.json").read_text())
    assert written["stopped_reason"] is None
    clamped = written["metrics"]["clamped_commands"]
    # The stage reaches its end well inside the 1 s hold at kp 20 mm/s per unit attenuation.
    assert 10 <= clamped <= written["n_samples"], written
    assert clamped == summary["metrics"]["clamped_commands"]


@pytest.mark.slow
def test_the_real_entry_point_refuses_a_negative_rate_at_once(tmp_path: Path) -> None:
    # `make control ARGS="controller=posture controller.params.rate_hz=-5"` once spun at 100 %
    # CPU with no output: on the rig, a loop that never ends with the motors powered.
    root = Path(__file__).resolve().parents[3]
    out = subprocess.run(
        [sys.executable, "-m", "pipeline.control", "controller=posture",
         "controller.params.rate_hz=-5", f"paths.reports={tmp_path}",
         f"hydra.run.dir={tmp_path / 'h'}"],
        cwd=root, capture_output=True, text=True, timeout=120,
        env={**os.environ, "HYDRA_FULL_ERROR": ""},
    )  # fmt: skip
    assert out.returncode == 1
    assert out.stderr.strip().splitlines() == [
        "error: controller 'posture' (configs/controller/posture.yaml): "
        "controller.params.rate_hz: must be > 0, got -5.0"
    ]
    assert not (tmp_path / "control").exists()
