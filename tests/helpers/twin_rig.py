"""Helpers for twin tests: a config with dotted overrides, a rig started without its camera."""

from __future__ import annotations

import copy
from typing import Any

from rig.config import RigConfig, load_rig_config, validate
from rig.interfaces import Rig
from rig.twin import make_twin_rig


def twin_config(seed: int = 0, **overrides: Any) -> RigConfig:
    """The twin's config with ``seed`` and overrides like ``twin__optics__enabled=False``."""
    cfg = copy.deepcopy(load_rig_config("twin"))
    cfg.seed = seed
    for key, value in overrides.items():
        *path, leaf = key.split("__")
        node = cfg
        for part in path:
            node = getattr(node, part)
        assert hasattr(node, leaf), key
        setattr(node, leaf, value)
    return validate(cfg, "rig")


#: Every random effect off: the twin's deterministic physics alone.
QUIET: dict[str, Any] = {
    "twin__optics__led__noise_enabled": False,
    "twin__optics__led__drift_enabled": False,
    "twin__contact__noise_enabled": False,
    "twin__motors__noise_enabled": False,
    "twin__clocks__enabled": False,
}


def started_rig(cfg: RigConfig, camera: bool = False) -> Rig:
    """A twin rig with its devices started (the camera only when asked: it is the slow one)."""
    rig = make_twin_rig(cfg)
    if camera:
        rig.start()
    else:
        for device in (rig.board, rig.stage, rig.motors):
            device.start()
    return rig
