"""Typed configs without Hydra: bounds on dataclass fields, :func:`validate` (naming the key),
and :func:`from_dict` to build the dataclasses from plain YAML.

The rig's config (:mod:`rig.config`) and the twin's (:mod:`rig.twin.config`) are written with
these pieces. See docs/pipeline.md ("Configs").
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "RANGE",
    "ConfigError",
    "JointValues",
    "PositiveJointValues",
    "from_dict",
    "nonneg",
    "positive",
    "validate",
]


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of bounds; the message names the key."""


def positive(**extra: Any) -> dict[str, Any]:
    """Field metadata: the value must be > 0."""
    return {"gt": 0.0, **extra}


def nonneg(**extra: Any) -> dict[str, Any]:
    """Field metadata: the value must be >= 0."""
    return {"ge": 0.0, **extra}


#: Field metadata: the value is a ``[min, max]`` pair.
RANGE = {"range": True}


@dataclass
class JointValues:
    """One scalar per joint (a row of Table 6 read column-wise, or a coupling weight)."""

    dip: float
    pip: float
    mcp: float

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.dip, self.pip, self.mcp)


@dataclass
class PositiveJointValues(JointValues):
    """Per-joint values that must all be strictly positive (lengths, radii)."""

    dip: float = field(metadata=positive())
    pip: float = field(metadata=positive())
    mcp: float = field(metadata=positive())


# --------------------------------------------------------------------------------------------
# Validation


def _check_value(path: str, value: Any, meta: typing.Mapping[str, Any]) -> None:
    if value is None:
        return
    if meta.get("range"):
        if not isinstance(value, list | tuple) or len(value) != 2:
            raise ConfigError(f"{path}: must be a [min, max] pair, got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        if lo > hi:
            raise ConfigError(f"{path}: range min {lo} is greater than max {hi}")
        return
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(f"{path}: must be one of {list(meta['choices'])}, got {value!r}")
    if isinstance(value, int | float) and not isinstance(value, bool):
        if meta.get("finite") and not math.isfinite(value):
            raise ConfigError(f"{path}: must be a finite number, got {value!r}")
        if "gt" in meta and not value > meta["gt"]:
            raise ConfigError(f"{path}: must be > {meta['gt']:g}, got {value!r}")
        if "ge" in meta and not value >= meta["ge"]:
            raise ConfigError(f"{path}: must be >= {meta['ge']:g}, got {value!r}")
        if "le" in meta and not value <= meta["le"]:
            raise ConfigError(f"{path}: must be <= {meta['le']:g}, got {value!r}")


def validate(obj: Any, path: str = "rig") -> Any:
    """Check every bound declared on a config dataclass tree; return ``obj``.

    Parameters
    ----------
    obj
        A dataclass instance (nested dataclasses and lists of them are walked).
    path
        Dotted key of ``obj`` in the composed config, used in error messages.

    Raises
    ------
    ConfigError
        Naming the first key whose value breaks its bound.

    Examples
    --------
    >>> from rig.config import LinkLengthsMm
    >>> validate(LinkLengthsMm(60.0, 48.0, 30.0, -1.0), "rig.finger.link_lengths_mm")
    Traceback (most recent call last):
    ...
    rig.schema.ConfigError: rig.finger.link_lengths_mm.distal: must be > 0, got -1.0
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            sub = f"{path}.{f.name}"
            _check_value(sub, value, f.metadata)
            validate(value, sub)
        hook = getattr(obj, "__validate__", None)
        if hook is not None:
            hook(path)
    elif isinstance(obj, list | tuple):
        for i, item in enumerate(obj):
            validate(item, f"{path}[{i}]")
    elif isinstance(obj, dict):
        for k, item in obj.items():
            validate(item, f"{path}.{k}")
    return obj


# --------------------------------------------------------------------------------------------
# Building dataclasses from plain dicts (the rig side has no OmegaConf)


def _resolve_type(tp: Any) -> Any:
    """Strip ``Optional``/``X | None`` down to the one non-None type, if there is one."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def from_dict(cls: type, data: Any, path: str) -> Any:
    """Build dataclass ``cls`` from nested dicts, naming unknown or missing keys.

    Parameters
    ----------
    cls
        Target dataclass.
    data
        Mapping of field names to values (nested mappings for nested dataclasses).
    path
        Dotted key of ``data`` for error messages.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping for {cls.__name__}, got {data!r}")
    path = path.lstrip(".")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        key = f"{path}.{unknown[0]}".lstrip(".")
        raise ConfigError(f"{key}: unknown key (known: {', '.join(sorted(names))})")
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        sub = f"{path}.{f.name}".lstrip(".")
        if f.name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{sub}: missing")
            continue
        tp = _resolve_type(hints[f.name])
        value = data[f.name]
        if value is None and type(None) in typing.get_args(hints[f.name]):
            kwargs[f.name] = None  # an optional value left unset (``null`` in the YAML)
            continue
        item_tp = typing.get_args(tp)[0] if typing.get_origin(tp) is list else None
        map_tp = typing.get_args(tp)[1] if typing.get_origin(tp) is dict else None
        if dataclasses.is_dataclass(tp) and value is not None:
            value = from_dict(tp, value, sub)
        elif dataclasses.is_dataclass(item_tp) and isinstance(value, list):
            value = [from_dict(item_tp, v, f"{sub}[{i}]") for i, v in enumerate(value)]
        elif dataclasses.is_dataclass(map_tp):
            if not isinstance(value, dict):
                raise ConfigError(f"{sub}: expected a mapping, got {value!r}")
            value = {k: from_dict(map_tp, v, f"{sub}.{k}") for k, v in value.items()}
        elif tp is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        elif tp in (float, int) and not _is_number(value):
            raise ConfigError(f"{sub}: expected a number, got {value!r}")
        elif tp is bool and not isinstance(value, bool):
            raise ConfigError(f"{sub}: expected true or false, got {value!r}")
        elif tp is str and not isinstance(value, str):
            raise ConfigError(f"{sub}: expected a string, got {value!r}")
        elif item_tp in (float, int) and isinstance(value, list):
            for i, item in enumerate(value):
                if not _is_number(item):
                    raise ConfigError(f"{sub}[{i}]: expected a number, got {item!r}")
            value = [float(v) for v in value] if item_tp is float else value
        kwargs[f.name] = value
    return cls(**kwargs)
