"""Controllers that run on the rig (or on the twin through the same interfaces).

Each controller module exposes ``run_closed_loop(params, rig_cfg, seed) -> ControlRun`` (plus the
plant it runs on, built by its caller: ``make_rig`` or ``make_world``) and ``check_params``, so
``make control ARGS="controller=<name>"`` can start any of them from
``configs/controller/<name>.yaml``. Families: :mod:`~rig.controllers.chain` (the chain's
rigid-body dynamics), :mod:`~rig.controllers.feedback` (loops fed by the live estimator),
:mod:`~rig.controllers.grasp` (anti-slip grasping); safety in :mod:`rig.controllers.safety`.
Controllers never import the twin. See docs/controllers.md.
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
