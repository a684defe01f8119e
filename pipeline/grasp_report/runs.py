"""The grasp report's runs: every scenario (Table 3, the bottle) under every controller.

Each run's params come from ``configs/controller/grasp_*.yaml`` (a composed ``controller=`` with
overrides replaces its file's), all checked against the rig before the first runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from pipeline.config import CONFIG_DIR, ConfigError, ControllerConfig
from rig.config import RigConfig
from rig.controllers.grasp.anti_slip import check_params, run_closed_loop
from rig.controllers.safety import ControlRun
from rig.twin.grasp import BottleWorld

#: The scenarios and controllers of ``metrics.json``.
SCENARIOS = ("table3", "bottle")
CONTROLLERS = ("none", "slip", "mrac")
#: Runs keyed by scenario, then controller.
Runs = dict[str, dict[str, ControlRun]]


def load_controller_params(name: str, config_dir: Path | str | None = None) -> dict[str, Any]:
    """The ``params:`` mapping of ``configs/controller/<name>.yaml``."""
    path = Path(config_dir or CONFIG_DIR) / "controller" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"grasp_report: no controller config {path}")
    doc = yaml.safe_load(path.read_text()) or {}
    if not isinstance(doc.get("params"), dict):
        raise ConfigError(f"{path}: params: missing or not a mapping")
    return doc["params"]


def config_for(
    scenario: str, controller: str, chosen: ControllerConfig | None = None
) -> tuple[str, dict[str, Any]]:
    """``(config name, params)`` of one run: table3 is one file with ``controller`` set.

    ``chosen``: the composed ``controller=<name>`` with its command-line overrides, whose
    params replace that file's for its runs.
    """
    name = "grasp_table3" if scenario == "table3" else f"grasp_{controller}"
    params = (
        dict(chosen.params)
        if chosen is not None and chosen.name == name
        else load_controller_params(name)
    )
    if scenario == "table3":
        params = {**params, "controller": controller}
    return name, params


def check_all(rig_cfg: RigConfig, chosen: ControllerConfig | None = None) -> None:
    """Every run's params typed and checked against the rig, before any of them runs."""
    names = {config_for(sc, c)[0] for sc in SCENARIOS for c in CONTROLLERS}
    if chosen is not None and chosen.name not in names:
        raise ConfigError(
            f"controller={chosen.name}: the grasp report runs {', '.join(sorted(names))}; "
            "choose one of them to override its params"
        )
    for scenario in SCENARIOS:
        for controller in CONTROLLERS:
            name, params = config_for(scenario, controller, chosen)
            try:
                check_params(params, rig_cfg)
            except ConfigError as exc:  # name the file as well as the key
                raise ConfigError(f"configs/controller/{name}.yaml: {exc}") from None


def run_all(rig_cfg: RigConfig, seed: int, chosen: ControllerConfig | None = None) -> Runs:
    """Every scenario under every controller on ``rig_cfg`` with noise seed ``seed``."""
    check_all(rig_cfg, chosen)
    runs: Runs = {}
    for scenario in SCENARIOS:
        runs[scenario] = {}
        for controller in CONTROLLERS:
            _, params = config_for(scenario, controller, chosen)
            runs[scenario][controller] = run_closed_loop(
                params, rig_cfg, seed, make_world=BottleWorld.for_rig
            )
    return runs
