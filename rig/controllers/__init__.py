"""Controllers that run on the rig (or on the twin through the same interfaces).

Each controller module exposes ``run_closed_loop(params, rig_cfg, seed) -> ControlRun`` so the
runner (:mod:`pipeline.control`, ``make control ARGS="controller=<name>"``) can start any of
them from ``configs/controller/<name>.yaml`` and plot what they return. Safety pieces every
controller uses live in :mod:`rig.controllers.safety`. Three families:

* :mod:`rig.controllers.chain`: model-based control on the chain's rigid-body dynamics;
* :mod:`rig.controllers.feedback`: loops fed by the live estimator on a rig;
* :mod:`rig.controllers.grasp`: anti-slip grasping with the tactile pad.

Twin-only scenarios (the chain's closed-loop simulation, the bottle world) live with the twin
in :mod:`rig.twin`.
"""

from __future__ import annotations

import importlib
from typing import Any

from rig.config import ConfigError, RigConfig


def check_params(module: str, name: str, params: dict[str, Any], rig_cfg: RigConfig) -> Any:
    """Type and check controller ``name``'s params against ``rig_cfg`` before anything runs.

    ``rig.controllers.<module>.check_params(params, rig_cfg)`` does the work (every controller
    has one, and its ``run_closed_loop`` calls it too); a :class:`ConfigError` names the
    controller, its config file and the key (``controller.params.rate_hz: must be > 0``).
    """
    check = getattr(importlib.import_module(f"rig.controllers.{module}"), "check_params", None)
    if check is None:
        raise ConfigError(f"controller {name!r}: rig.controllers.{module} has no check_params")
    try:
        return check(dict(params or {}), rig_cfg)
    except ConfigError as exc:
        text = str(exc).removeprefix(f"controller {name!r}: ")
        raise ConfigError(f"controller {name!r} (configs/controller/{name}.yaml): {text}") from None
