"""The tactile, grasp and press-surface settings checked before anything runs, whether they come
from the command line or from a YAML file, each refusal one line naming the key.

Every row runs the real job behind :func:`pipeline.cli.run_cli` and
:func:`pipeline.cli.user_errors` on the real Hydra compose; the YAML rows compose a copy of the
repository's configs with one value edited.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from pipeline import capture, control, grasp_report
from pipeline.cli import run_cli, user_errors
from pipeline.config import CONFIG_DIR, compose, validate_config
from pipeline.tactile import report as tactile_report
from pipeline.tactile import tilt_fit as tactile_tilt_fit

#: (job, overrides, the one line's start, exit status); ``{t}`` is the test's folder.
COMMAND_LINE = [
    (tactile_report, ["tactile.stickslip.dt_s=-0.001"], "tactile.stickslip.dt_s: must be > 0", 1),
    (tactile_report, ["tactile.stickslip.dt_s=abc"], "Error merging override tactile.stickslip", 2),
    (
        tactile_report,
        ["tactile.stickslip.normal_forces_n=[-3]"],
        "tactile.stickslip.normal_forces_n[0]: -3 N is outside the pad's linear range 1-5 N",
        1,
    ),
    (
        tactile_report,
        ["tactile.stickslip.materials=[glass]"],
        "tactile.stickslip.materials[0]: 'glass' is not one of the pad's materials",
        1,
    ),
    (
        tactile_report,
        ["tactile.stickslip.indenters.rod.mu_coulomb=2"],
        "tactile.stickslip.indenters.rod.mu_coulomb: 2 is above mu_static 0.8",
        1,
    ),
    (
        tactile_report,
        ["tactile.stickslip.threshold_grid.pre_slip_fraction=[0.5,1.5]"],
        "tactile.stickslip.threshold_grid.pre_slip_fraction[1]: 1.5 is out of bounds",
        1,
    ),
    (
        tactile_tilt_fit,
        ["tactile.tilt_fit.sample_every=0"],
        "tactile.tilt_fit.sample_every: must be >= 1, got 0",
        1,
    ),
    (
        tactile_tilt_fit,
        ["tactile.tilt_fit.tilt_range_deg=[0,40]"],
        "tactile.tilt_fit.tilt_range_deg: 40 deg is past the largest valid tilt",
        1,
    ),
    (
        grasp_report,
        ["controller=grasp_slip", "controller.params.dt_s=-1"],
        "configs/controller/grasp_slip.yaml: controller.params.dt_s: must be > 0, got -1",
        1,
    ),
    (
        grasp_report,
        ["controller=grasp_table3", "controller.params.duration_s=inf"],
        "configs/controller/grasp_table3.yaml: controller.params.duration_s: must be a finite",
        1,
    ),
    (grasp_report, ["controller=posture"], "controller=posture: the grasp report runs grasp_", 1),
    (
        capture,
        ["protocol=press", "protocol.phases.1.surfaces=[soft,glass]"],
        "protocol.phases[1].surfaces[1]: 'glass' is not a stage surface (one of soft, hard, none)",
        1,
    ),
]

#: (job, file under configs/, line replaced, replacement, the one line's start, exit status).
YAML = [
    (
        tactile_tilt_fit,
        "tactile/tilt_fit.yaml",
        "sample_every: 20",
        "sample_every: abc",
        "tactile.tilt_fit.sample_every: In 'tactile/tilt_fit'",
        2,
    ),
    (
        tactile_report,
        "tactile/stickslip.yaml",
        "dt_s: 0.001",
        "dt_s: -0.001",
        "tactile.stickslip.dt_s: must be > 0, got -0.001",
        1,
    ),
    (
        tactile_report,
        "tactile/stickslip.yaml",
        "normal_forces_n: [1.0, 2.0, 3.0]",
        "normal_forces_n: [-3]",
        "tactile.stickslip.normal_forces_n[0]: -3 N is outside",
        1,
    ),
    (
        control,
        "controller/posture.yaml",
        "rate_hz: 50.0",
        "rate_hz: -5",
        "controller 'posture' (configs/controller/posture.yaml): controller.params.rate_hz: must",
        1,
    ),
    (
        control,
        "controller/attenuation.yaml",
        "hold_s: 8.0",
        "hold_s: abc",
        "controller 'attenuation' (configs/controller/attenuation.yaml): controller.params.hold_s:",
        1,
    ),
    (
        control,
        "controller/grasp_mrac.yaml",
        "gamma: [3.5, 3.5, 3.5]",
        "gamma: [3.5, .inf, 3.5]",
        "controller 'grasp_mrac' (configs/controller/grasp_mrac.yaml): "
        "controller.params.mrac.gamma: rates must be finite",
        1,
    ),
    (
        capture,
        "protocol/press.yaml",
        "surfaces: [soft, hard]",
        "surfaces: [soft, sand]",
        "protocol.phases[1].surfaces[1]: 'sand' is not a stage surface",
        1,
    ),
]


def _paths(tmp_path: Path) -> list[str]:
    return [f"paths.{k}={tmp_path / k}" for k in ("raw", "reports", "models")]


def _refused(job, args: list[str], config_dir: Path | None, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as info:
        run_cli(lambda: user_errors(job.run)(compose(args, config_dir=config_dir)), args)
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return int(info.value.code), err


def _nothing_written(tmp_path: Path) -> None:
    left = [p for k in ("raw", "reports", "models") for p in (tmp_path / k).glob("**/*")]
    assert left == [], left  # no recording, .partial, lock, report or model


@pytest.mark.parametrize(
    ("job", "args", "message", "code"),
    COMMAND_LINE,
    ids=[f"{r[0].__name__.rsplit('.', 1)[-1]}:{' '.join(r[1])}" for r in COMMAND_LINE],
)
def test_a_bad_setting_on_the_command_line(job, args, message, code, tmp_path, capsys) -> None:
    status, err = _refused(job, [*args, *_paths(tmp_path)], None, capsys)
    assert status == code and err.startswith(f"error: {message}"), err
    _nothing_written(tmp_path)


@pytest.mark.parametrize(
    ("job", "name", "old", "new", "message", "code"), YAML, ids=[f"{r[1]}:{r[3]}" for r in YAML]
)
def test_a_bad_setting_in_a_yaml_file(job, name, old, new, message, code, tmp_path, capsys):
    configs = tmp_path / "configs"
    shutil.copytree(CONFIG_DIR, configs)
    path = configs / name
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))
    choice = {capture: ["protocol=press"], control: [f"controller={Path(name).stem}"]}
    args = [*_paths(tmp_path), *choice.get(job, [])]
    status, err = _refused(job, args, configs, capsys)
    assert status == code and err.startswith(f"error: {message}"), err
    _nothing_written(tmp_path)


def test_the_tactile_settings_are_overridden_from_the_command_line(tmp_path: Path) -> None:
    over = {"materials": "[mold_star_20t]", "normal_forces_n": "[2.5]", "duration_s": "1.5"}
    args = [*_paths(tmp_path), *(f"tactile.stickslip.{k}={v}" for k, v in over.items())]
    typed = validate_config(compose(args))
    assert typed.tactile is not None and typed.tactile.stickslip.normal_forces_n == [2.5]
    tactile_report.run(compose(args))
    text = (tmp_path / "reports" / "tactile" / "tactile_report.md").read_text()
    # One material, three indenters, one force: the override reached the job.
    rows = [line for line in text.splitlines() if line.startswith("| mold_star_20t |")]
    assert len(rows) == 3 and all("| 2.5 |" in r for r in rows), rows
    assert "dragon_skin_10" not in text
    doc = json.loads((tmp_path / "reports" / "tactile" / "metrics.json").read_text())
    assert set(doc) == {"phases", "latency_ms", "false_alarms_per_min", "baseline"}
