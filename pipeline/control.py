"""Control stage: run one closed-loop controller on the rig (the twin by default), plot it.

``python -m pipeline.control controller=<name>`` (``make control ARGS="controller=<name>"``)
composes ``configs/controller/<name>.yaml`` (``name``, ``module``, ``params``), imports
``rig.controllers.<module>``, calls its ``run_closed_loop(params, rig_cfg, rig.seed)`` and writes
``reports/control/<name>/metrics.json`` and ``traces.png`` (every trace over time, its reference
on the same axis, the stop reason in the title). A controller stops itself on stale or invalid
feedback and on Ctrl-C, returning what it recorded; the runner writes that too. With
``live.enabled`` the controller's :class:`~rig.controllers.feedback.loop.EstimatorLoop` shows its
readings, estimates, commands and safety events in Foxglove as it runs (:mod:`pipeline.live`).
"""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import hydra
import matplotlib
import numpy as np
from omegaconf import DictConfig

from pipeline.cli import run_cli, user_errors
from pipeline.config import CONFIG_DIR, ConfigError, validate_config
from pipeline.live import live_view
from pipeline.progress import progress_bar
from rig.controllers import check_params
from rig.controllers.safety import ControlRun
from rig.interfaces import live_sink_scope

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after choosing the headless backend

log = logging.getLogger(__name__)


def available_controllers(config_dir: Path | str | None = None) -> list[str]:
    """Names of the configs under ``configs/controller/``."""
    folder = Path(config_dir or CONFIG_DIR) / "controller"
    return sorted(p.stem for p in folder.glob("*.yaml"))


def load_controller(name: str, module: str) -> Callable[..., ControlRun]:
    """``rig.controllers.<module>.run_closed_loop``, or a :class:`ConfigError` naming the gap."""
    qualified = f"rig.controllers.{module}"
    try:
        mod = importlib.import_module(qualified)
    except ModuleNotFoundError as exc:
        if exc.name != qualified:
            raise  # the module exists but one of its own imports is missing
        raise ConfigError(
            f"controller {name!r}: no module {qualified} (controller.module: {module!r} in "
            f"configs/controller/{name}.yaml)"
        ) from exc
    fn = getattr(mod, "run_closed_loop", None)
    if not callable(fn):
        raise ConfigError(
            f"controller {name!r}: {qualified} has no run_closed_loop(params, rig_cfg, seed)"
        )
    return fn


def _finite_or_none(value: float) -> float | None:
    # JSON has no NaN; a metric a stopped run could not compute is written as null.
    return float(value) if math.isfinite(value) else None


def plot_run(run: ControlRun, path: Path) -> None:
    """Every trace over ``t_s`` in its own panel, its reference dashed on the same axis."""
    refs = set(run.reference.values())
    names = [k for k in run.traces if k not in refs]
    ncols = 2 if len(names) > 3 else 1
    nrows = max(1, math.ceil(len(names) / ncols))
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(6.0 * ncols, 2.0 * nrows + 0.8), sharex=True, squeeze=False
    )
    for ax, name in zip(axes.flat, names, strict=False):
        ax.plot(run.t_s, run.traces[name], lw=1.2, label=name)
        ref = run.reference.get(name)
        if ref is not None and ref in run.traces:
            ax.plot(run.t_s, run.traces[ref], "--", lw=1.0, color="0.3", label=ref)
            ax.legend(loc="best", fontsize=7)
        ax.set_ylabel(name, fontsize=8)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t_s")
    title = (
        run.name if run.stopped_reason is None else f"{run.name} - stopped: {run.stopped_reason}"
    )
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _progress_kwargs(fn: Callable[..., ControlRun], params: dict[str, Any]) -> dict[str, Any]:
    """An ``on_step`` progress callback, for controllers that accept one."""
    sig = inspect.signature(fn)
    accepts = "on_step" in sig.parameters or any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values()
    )
    total = params.get("duration_s")
    if not accepts or not isinstance(total, int | float):
        return {}
    bar = progress_bar(
        total=float(total),
        desc="control",
        leave=False,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}]",
    )

    def on_step(_step: int, t_s: float) -> None:
        bar.update(max(0.0, t_s - bar.n))

    return {"on_step": on_step, "_bar": bar}


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run the configured controller closed-loop; write its metrics and plot; return them.

    Raises
    ------
    ConfigError
        No controller chosen, or its module / ``run_closed_loop`` is missing.
    """
    typed = validate_config(cfg)
    if typed.controller is None:
        raise ConfigError(
            "controller: choose one with controller=<name> "
            f"(available: {', '.join(available_controllers()) or 'none'})"
        )
    ctl = typed.controller
    fn = load_controller(ctl.name, ctl.module)
    check_params(ctl.module, ctl.name, ctl.params, typed.rig)  # before any device or view starts
    kwargs = _progress_kwargs(fn, ctl.params)
    bar = kwargs.pop("_bar", None)
    try:
        with (
            live_view(typed, name=f"fibercal control {ctl.name}", kind="control") as view,
            live_sink_scope(view),
        ):
            result = fn(dict(ctl.params), typed.rig, typed.rig.seed, **kwargs)
    finally:
        if bar is not None:
            bar.close()
    out = Path(typed.paths.reports) / "control" / ctl.name
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {
        "controller": ctl.name,
        "module": ctl.module,
        "rig": typed.rig.kind,
        "seed": typed.rig.seed,
        "stopped_reason": result.stopped_reason,
        "n_samples": int(np.asarray(result.t_s).size),
        "metrics": {k: _finite_or_none(float(v)) for k, v in result.metrics.items()},
        # Per estimator: "calibrated" or "uncalibrated[: why]" (EstimatorLoop.calibrate).
        "calibration": result.extra.get("calibration"),
    }
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_run(result, out / "traces.png")
    summary["out_dir"] = str(out)
    return summary


def format_summary(summary: dict[str, Any]) -> str:
    """The metrics as a readable block."""
    lines = [
        f"controller {summary['controller']} on {summary['rig']} (seed {summary['seed']}) -> "
        f"{summary['out_dir']}",
        f"  stopped: {summary['stopped_reason'] or 'no (completed)'}",
        *(f"  estimator {k}: {v}" for k, v in (summary.get("calibration") or {}).items()),
    ]
    lines += [f"  {k}: {'n/a' if v is None else f'{v:.6g}'}" for k, v in summary["metrics"].items()]
    return "\n".join(lines)


@hydra.main(config_path="../configs", config_name="config", version_base="1.3")
@user_errors
def main(cfg: DictConfig) -> None:
    """Entry point: ``python -m pipeline.control controller=<name> key=value ...``."""
    print(format_summary(run(cfg)))


if __name__ == "__main__":
    run_cli(main)
