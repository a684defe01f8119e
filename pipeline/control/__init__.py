"""Control stage: run one closed-loop controller on the rig (the twin by default), report it.

``python -m pipeline.control controller=<name> [session=<s> labels=camera|none]`` (``make
control``) calls ``rig.controllers.<module>.run_closed_loop(params, rig_cfg, rig.seed)`` and
writes ``reports/control/<name>/`` (``report.md``, ``metrics.json``, ``traces.png``) whole or
not at all; ``session=<s>`` runs on that session's calibrated models. See docs/controllers.md.
"""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from omegaconf import DictConfig

from pipeline.capture import make_rig
from pipeline.config import CONFIG_DIR, Config, ConfigError, validate_config
from pipeline.files import clear_leftovers, exclusive_lock, whole_folder
from pipeline.live import live_view
from pipeline.models import flatten
from pipeline.progress import progress_bar
from rig.controllers import check_params
from rig.controllers.safety import ControlRun
from rig.estimator import EstimatorBank, LiveEstimator, load_all
from rig.estimator.artifact import ArtifactError, load_artifact, resolve_artifact_path
from rig.interfaces import live_sink_scope
from rig.twin.grasp import BottleWorld

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after choosing the headless backend

log = logging.getLogger(__name__)


#: Every metric a controller reports: ``(name, unit, definition)``; in a name ``<i>`` is a hold's
#: index, ``<joint>`` one of abd, mcp, pip, dip and ``<axis>`` x, y or z. A unit given as a dict
#: depends on ``params.mode``. docs/controllers.md lists the same table.
METRICS: tuple[tuple[str, str | dict[str, str], str], ...] = (
    # chain: computed_torque, task_space
    ("max_error_deg", "deg", "largest joint error from the reference while tracking"),
    ("rms_error_deg", "deg", "rms joint error from the reference while tracking, all joints"),
    ("final_error_deg", "deg", "largest joint error at the last step"),
    ("max_error_<joint>_deg", "deg", "largest error of that joint while tracking"),
    ("max_settle_error_deg", "deg", "largest joint error while settling, before tracking"),
    ("max_error_mm", "mm", "largest distance of the tip from its reference while tracking"),
    ("rms_error_mm", "mm", "rms distance of the tip from its reference while tracking"),
    ("max_error_<axis>_mm", "mm", "largest tip error along that axis of the thesis's frame"),
    ("max_surface_residual_mm", "mm", "largest distance of the tip from the thesis's surface"),
    ("max_settle_error_mm", "mm", "largest tip distance from the reference while settling"),
    ("min_joint_margin_deg", "deg", "smallest distance of a joint from its range's ends"),
    ("max_torque_fraction", "1", "largest joint torque as a share of its tendon limit"),
    ("tendon_infeasible_fraction", "1", "share of steps whose joint torque two pulling tendons "
     "(0 to the tension limit) miss by more than tendon_tolerance_frac of its size"),
    ("tendon_residual_max_nmm", "N mm", "largest joint torque the closest tendon tensions miss"),
    ("tendon_residual_rms_nmm", "N mm", "rms of the joint torque the closest tendon tensions "
     "miss"),
    ("flexor_max_n", "N", "largest flexor tension the joint torques need (closest in reach)"),
    ("extensor_max_n", "N", "largest extensor tension the joint torques need (closest in reach)"),
    ("torque_version_rms_error_deg", "deg", "rms_error_deg of the joint-torque law on the same "
     "plant and reference, same run"),
    ("torque_version_max_error_deg", "deg", "max_error_deg of the joint-torque law, same plant, "
     "reference and run"),
    ("torque_version_tendon_infeasible_fraction", "1", "tendon_infeasible_fraction of the "
     "joint-torque law, same plant, reference and run"),
    ("torque_version_completed", "1", "completed of the joint-torque law, same plant, reference "
     "and run"),
    ("clamped_commands", "1", "commands the safety clamps cut (count)"),
    ("duration_s", "s", "time run, to the last step"),
    ("completed", "1", "1 when the run ended without a stop, else 0"),
    # feedback: posture
    ("tracking_rmse_deg", "deg", "rms of true minus desired total angle, held part of each "
     "step"),
    ("tracking_max_error_deg", "deg", "largest absolute true minus desired total angle, "
     "held part of each step"),
    ("estimated_tracking_rmse_deg", "deg", "rms of estimated minus desired total angle (what "
     "the loop sees), held part of each step"),
    ("estimator_rmse_deg", "deg", "rms of estimated minus true total angle, every step"),
    # feedback: contact force (attenuation, force)
    ("i_ref_counts", "counts", "photodiode reading before contact, the attenuation reference"),
    ("tare_n", "N", "force estimate at the posture before contact, taken off every estimate"),
    ("target_<i>", {"force": "N", "attenuation": "1"}, "setpoint of hold i: tip force, or "
     "share of the pre-contact light lost"),
    ("attenuation_<i>", "1", "mean share of the pre-contact light lost, second half of hold i"),
    ("true_force_n_<i>", "N", "mean true tip force, second half of hold i (twin)"),
    ("estimated_force_n_<i>", "N", "mean estimated tip force (tared), second half of hold i"),
    ("error_<i>", {"force": "N", "attenuation": "1"}, "mean controlled quantity minus the "
     "setpoint, second half of hold i"),
    # grasp: bottle and Table 3
    ("tracking_rmse_mm", "mm", "rms of the slip from the reference model's (eq. 7)"),
    ("sensor_tracking_rmse_mm", "mm", "rms of the pad's slip reading from its reference"),
    ("slip_mm", "mm", "largest slip of the object past where it started"),
    ("dropped", "1", "1 when the object fell, else 0"),
    ("drop_time_s", "s", "when the object fell (n/a when it did not)"),
    ("max_abs_sensor_slip_rate_after_impact_mm_s", "mm/s", "largest absolute slip rate the pad "
     "reported, from 1 s after the first impact"),
    ("max_abs_slip_rate_after_impact_mm_s", "mm/s", "largest absolute true slip "
     "rate from 1 s after the first impact"),
    ("max_abs_slip_rate_mm_s", "mm/s", "largest absolute true slip rate of the run"),
    ("max_grip_force_n", "N", "largest grip force"),
    ("final_grip_force_n", "N", "grip force at the end"),
    ("final_distance_mm", "mm", "jaw distance at the end"),
    ("final_mass_kg", "kg", "the bottle's mass at the end"),
    ("max_friction_utilisation", "1", "largest share of the static friction limit used, "
     "after the first impact"),
    ("slip_alarms_n", "1", "times the phase classifier entered slip (count)"),
    ("feedback_level_range_v", "V", "range of the 6 Hz averaged intensity from 1 s after the "
     "first impact (Fig. 8a's level)"),
    ("feedback_step_error_max_v", "V", "largest change of the averaged intensity between "
     "successive control steps, from 1 s after the first impact (Fig. 8a's error)"),
    ("slip_rate_in_band_share", "1", "share of the time from 1 s after the first impact with "
     "the true slip rate within +-0.2 mm/s (Fig. 17)"),
    ("settle_time_s", "s", "when the slip rate last entered its tolerance band"),
    ("slip_rate_tol_mm_s", "mm/s", "the slip-rate tolerance band settling is measured against"),
    ("final_abs_slip_rate_mm_s", "mm/s", "absolute slip rate at the end"),
    ("final_x_mm", "mm", "slip deformation at the end"),
    ("tracking_max_abs_mm", "mm", "largest absolute slip minus reference"),
    ("tracking_max_abs_after_settle_mm", "mm", "largest absolute slip minus "
     "reference, after settling"),
    ("theta_hat_final_mm", "mm", "MRAC's estimate of the plant's offset at the end"),
    ("theta_true_mm", "mm", "the plant's true offset"),
)  # fmt: skip

#: Params that say what the controller aims at, recorded as its setpoints.
SETPOINT_RE = re.compile(r"setpoint|target|start_deg|end_deg|posture|surface_p|x_range|amplitude")
#: Params naming a model artifact the controller loads.
MODEL_PARAMS = ("model",)


class ControlBusy(RuntimeError):
    """Another run of the same controller holds its report folder."""


def metric_definition(name: str, params: dict[str, Any]) -> tuple[str, str] | None:
    """``(unit, definition)`` of a metric (:data:`METRICS`), or ``None`` if it has none."""
    for documented, unit, words in METRICS:
        pattern = re.escape(documented)
        for slot, rx in (("<i>", r"\d+"), ("<joint>", "(abd|mcp|pip|dip)"), ("<axis>", "[xyz]")):
            pattern = pattern.replace(re.escape(slot), rx)
        if re.fullmatch(pattern, name):
            if isinstance(unit, dict):
                unit = unit.get(str(params.get("mode")), " or ".join(sorted(set(unit.values()))))
            return unit, words
    return None


def session_models(typed: Config, name: str, module: str, params: dict[str, Any]) -> dict:
    """The model versions the controller runs on, ``{target: {"param", "path", "version",
    "manifest_sha256", "session", "labels"}}`` (:meth:`EstimatorBank.versions`); with
    ``session=<s>``, each model param of ``params`` is pointed at that session's calibrated
    version of its target first.

    Raises
    ------
    ConfigError
        ``session`` given to a controller that runs on no model.
    """
    keys = [k for k in MODEL_PARAMS if isinstance(params.get(k), str)]
    if typed.session and not keys:
        raise ConfigError(
            f"controller {name!r} runs on no model: session={typed.session} has nothing to "
            "calibrate (the estimator-fed controllers: posture, force)"
        )
    needs = getattr(sys.modules.get(f"rig.controllers.{module}"), "TARGET", None)
    out: dict[str, dict[str, Any]] = {}
    for key in keys:
        if typed.session:
            target = needs or _target_of(params[key])
            bank = load_all(
                typed.paths.models, [target], session=typed.session, labels=typed.labels
            )
        else:
            bank = EstimatorBank([LiveEstimator.load(params[key])])
        for target, version in bank.versions().items():
            params[key] = version["path"]
            out[target] = {"param": key, **version}
    return out


def _target_of(ref: str) -> str:
    try:
        return load_artifact(resolve_artifact_path(ref)).target
    except ArtifactError:  # not on disk here: the target folder the reference names
        path = Path(ref)
        return path.parent.name if path.name == "latest" or path.name[:1] == "v" else path.name


def estimator_error(run: ControlRun) -> dict[str, dict[str, float | None]]:
    """The estimator's own error over the run, per estimated trace with a truth beside it
    (``estimated_<x>`` and ``true_<x>``, the twin's): rms, mean, largest, samples, and the
    share inside the 95 % interval where the run traced the estimate's std
    (:func:`pipeline.evaluate.metrics.regression_metrics`)."""
    # Here, not at the top: importing the evaluate package brings pandas, which a control
    # command never needs to start (a refused setting answers a third sooner).
    from pipeline.evaluate.metrics import regression_metrics

    out = {}
    std_name = next((k for k in run.traces if k.startswith("estimate_std")), None)
    for name, est in run.traces.items():
        if not name.startswith("estimated_") or f"true_{name[10:]}" not in run.traces:
            continue
        truth = np.asarray(run.traces[f"true_{name[10:]}"], np.float64)
        m = regression_metrics(truth, np.asarray(est, np.float64))
        some = m["n"] > 0
        fig: dict[str, float | None] = {
            "rmse": m["rmse"] if some else None,
            "bias": m["bias"] if some else None,
            "max_abs": m["max_error"] if some else None,
            "samples": m["n"],
        }
        if std_name is not None:
            sd = regression_metrics(
                truth, np.asarray(est, np.float64), np.asarray(run.traces[std_name], np.float64)
            )
            fig["coverage_95"] = sd["coverage_95"] if sd["n"] else None
        out[name[10:]] = fig
    return out


def _unit_of_param(key: str, params: dict[str, Any]) -> str:
    if key == "targets":
        return "N" if params.get("mode") == "force" else "1 (share of the pre-contact light)"
    for suffix, unit in (("_deg", "deg"), ("_mm", "mm"), ("_m", "m"), ("_s", "s"), ("_n", "N")):
        if key.endswith(suffix):
            return unit
    return "see the controller's config"


def render_report(summary: dict[str, Any], params: dict[str, Any]) -> str:
    """``report.md`` of a control run, from its summary (every figure measured by this run)."""
    name = summary["controller"]
    stopped = summary["stopped_reason"]
    lines = [
        f"# Control run: {name}",
        "",
        f"Controller `{name}` (`rig.controllers.{summary['module']}`) on rig "
        f"`{summary['rig']}`, seed {summary['seed']}: {summary['n_samples']} samples, "
        f"{'completed' if stopped is None else 'stopped: ' + stopped}. Settings: "
        f"`configs/controller/{name}.yaml` with the run's overrides; traces over time in "
        "`traces.png`, every figure in `metrics.json`.",
        "",
        "## Setpoints",
        "",
    ]
    flat = flatten(params)
    points = {k: v for k, v in flat.items() if SETPOINT_RE.search(k)}
    if points:
        lines += ["| setting | value | unit |", "|---|---|---|"]
        lines += [f"| `{k}` | {v} | {_unit_of_param(k, params)} |" for k, v in points.items()]
    else:
        lines.append("No setpoint settings.")
    lines += ["", "## Models", ""]
    models = summary.get("models") or {}
    if models:
        lines += [
            "| target | version | folder | manifest SHA-256 | session | labels | in the loop |",
            "|---|---|---|---|---|---|---|",
        ]
        status = summary.get("calibration") or {}
        for target, v in models.items():
            loop = next(iter(status.values()), "") if len(status) == 1 else status.get(target, "")
            lines.append(
                f"| {target} | {v['version']} | `{v['path']}` | `{v['manifest_sha256']}` | "
                f"{v['session'] or '-'} | {v['labels'] or '-'} | {loop or '-'} |"
            )
    else:
        lines.append("The controller runs on no model.")
    lines += ["", "## The estimator's own error", ""]
    err = summary.get("estimator_error") or {}
    if err:
        lines += [
            "Estimate minus the twin's truth over every step of the run (the controller never "
            "sees the truth):",
            "",
            "| estimate | RMSE | bias | largest | 95 % coverage (share) | samples |",
            "|---|---|---|---|---|---|",
        ]
        for x, f in err.items():
            unit = _unit_of_param(x, {})

            def cell(v: Any, unit: str = unit) -> str:
                return "-" if v is None else f"{v:.4g} {unit}"

            cov = f.get("coverage_95")
            lines.append(
                f"| {x} | {cell(f['rmse'])} | {cell(f['bias'])} | {cell(f['max_abs'])} | "
                f"{'-' if cov is None else f'{cov:.3f}'} | {f['samples']} |"
            )
    elif models:
        lines.append("Not measured: the run has no truth (on the rig, compare with camera labels).")
    else:
        lines.append("No estimator in the loop.")
    lines += ["", "## Metrics", "", "| metric | value | unit | definition |", "|---|---|---|---|"]
    for key, value in summary["metrics"].items():
        unit, words = metric_definition(key, params) or ("?", "not defined")
        cell = "n/a" if value is None else f"{value:.6g}"
        lines.append(f"| `{key}` | {cell} | {unit} | {words} |")
    return "\n".join(lines) + "\n"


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


def _plant_kwargs(fn: Callable[..., ControlRun]) -> dict[str, Any]:
    """The builders of the plant a controller runs on, for controllers that take one (a
    controller builds no twin itself): the rig's devices for ``rig.kind``, the bottle world."""
    wants = inspect.signature(fn).parameters
    out: dict[str, Any] = {}
    if "make_rig" in wants:
        out["make_rig"] = make_rig
    if "make_world" in wants:
        out["make_world"] = BottleWorld.for_rig
    return out


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run the configured controller closed-loop; write its report, metrics and plot; return
    the summary.

    Raises
    ------
    ConfigError
        No controller chosen, or its module / ``run_closed_loop`` is missing.
    FileExistsError
        An earlier run's report is there and ``overwrite`` is false (checked before running).
    ControlBusy
        Another run of the same controller is writing its report.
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
    out = Path(typed.paths.reports) / "control" / ctl.name

    def busy(pid: str) -> ControlBusy:
        return ControlBusy(f"{out}: controller {ctl.name} is being run (pid {pid}); wait for it")

    with exclusive_lock(out.parent / f".{ctl.name}.lock", busy):
        if out.exists() and not typed.overwrite:
            raise FileExistsError(
                f"{out}: an earlier run of controller {ctl.name}; pass overwrite=true to replace it"
            )
        params = dict(ctl.params)
        models = session_models(typed, ctl.name, ctl.module, params)
        kwargs = _progress_kwargs(fn, params)
        kwargs.update(_plant_kwargs(fn))
        bar = kwargs.pop("_bar", None)
        try:
            with (
                live_view(typed, name=f"fibercal control {ctl.name}", kind="control") as view,
                live_sink_scope(view),
            ):
                result = fn(params, typed.rig, typed.rig.seed, **kwargs)
        finally:
            if bar is not None:
                bar.close()
        summary: dict[str, Any] = {
            "controller": ctl.name,
            "module": ctl.module,
            "rig": typed.rig.kind,
            "seed": typed.rig.seed,
            "session": typed.session,
            "labels": typed.labels if typed.session else None,
            "stopped_reason": result.stopped_reason,
            "n_samples": int(np.asarray(result.t_s).size),
            "metrics": {k: _finite_or_none(float(v)) for k, v in result.metrics.items()},
            # Per estimator: "calibrated" or "uncalibrated[: why]" (EstimatorLoop.calibrate).
            "calibration": result.extra.get("calibration"),
            "models": models,
            "estimator_error": estimator_error(result),
            "params": params,
        }
        clear_leftovers(out.parent)  # what a killed run of a controller left behind
        with whole_folder(out) as tmp:  # the earlier run, whole, until this one is
            (tmp / "metrics.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
            plot_run(result, tmp / "traces.png")
            (tmp / "report.md").write_text(render_report(summary, params))
    summary["out_dir"] = str(out)
    return summary


def format_summary(summary: dict[str, Any]) -> str:
    """The metrics as a readable block."""
    lines = [
        f"controller {summary['controller']} on {summary['rig']} (seed {summary['seed']}) -> "
        f"{summary['out_dir']}",
        f"  stopped: {summary['stopped_reason'] or 'no (completed)'}",
        *(f"  estimator {k}: {v}" for k, v in (summary.get("calibration") or {}).items()),
        *(
            f"  model {t}: {v['version']} ({v['path']}, manifest {v['manifest_sha256'][:12]})"
            for t, v in (summary.get("models") or {}).items()
        ),
        *(
            f"  estimator error {x}: rmse {f['rmse']:.4g} over {f['samples']} samples (truth)"
            for x, f in (summary.get("estimator_error") or {}).items()
            if f["rmse"] is not None
        ),
    ]
    lines += [f"  {k}: {'n/a' if v is None else f'{v:.6g}'}" for k, v in summary["metrics"].items()]
    return "\n".join(lines)
