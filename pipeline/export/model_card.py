"""The model card (``card.md``) of an artifact and the headline figures ``make models`` shows.

The headlines are what matters on a new mounting, read from what ``pipeline.evaluate`` writes in
``metrics.json``: the model on sessions it never saw (``methods.model.<target>.loso``) and on a
new session after its calibration routine (``new_session.<target>.<mode>``). The random split
(rows of the sessions trained on) stands in only when neither is there, and says so.
"""

from __future__ import annotations

import math
from typing import Any

#: What each target is, in words (the card's first line).
TARGET_WORDS = {
    "theta_total_deg": "the total bending angle of the finger (DIP + PIP + MCP flexion)",
    "theta_dip_deg": "the DIP (distal) joint angle",
    "theta_pip_deg": "the PIP (middle) joint angle",
    "theta_mcp_deg": "the MCP (knuckle) joint angle",
    "force_n": "the fingertip contact force",
}

_TARGET_SUFFIXES = (("_deg", "deg"), ("_mm", "mm"), ("_n", "N"), ("_s", "s"), ("_v", "V"))

#: The new-session modes of ``metrics.json``, in words, best first.
MODE_WORDS = (
    ("camera", "new session, after the camera routine"),
    ("none", "new session, after the camera-free routine"),
    ("uncalibrated", "new session, uncalibrated"),
)


def unit_of(name: str) -> str:
    """Unit from a name's suffix (``theta_total_deg`` -> ``deg``, ``force_n`` -> ``N``)."""
    for suffix, unit in _TARGET_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return "1"


def _number(node: Any, *keys: str) -> float | None:
    for key in keys:
        if not isinstance(node, dict):
            return None
        node = node.get(key)
    if isinstance(node, int | float) and not isinstance(node, bool) and math.isfinite(node):
        return float(node)
    return None


def headline_metrics(evaluation: Any, target: str, limit: int = 50) -> list[tuple[str, float]]:
    """``(label, value)`` of the figures that matter on a new mounting, RMSEs (in the target's
    unit) first, then 95 % coverages (a share); ``[]`` when ``evaluation`` has none.

    Examples
    --------
    >>> ev = {"methods": {"model": {"force_n": {"loso": {"labels": {"rmse": 0.4}}}}},
    ...       "new_session": {"force_n": {"camera": {"rmse_truth": 0.2, "coverage": 0.95}}}}
    >>> headline_metrics(ev, "force_n")  # doctest: +NORMALIZE_WHITESPACE
    [('unseen session: RMSE vs labels', 0.4),
     ('new session, after the camera routine: RMSE vs truth', 0.2),
     ('new session, after the camera routine: 95 % coverage', 0.95)]
    """
    if not isinstance(evaluation, dict):
        return []
    model = ((evaluation.get("methods") or {}).get("model") or {}).get(target) or {}
    new = (evaluation.get("new_session") or {}).get(target) or {}
    rmse: list[tuple[str, float | None]] = []
    coverage: list[tuple[str, float | None]] = []
    for kind, words in (("loso", "unseen session"), ("random", "random split of the sessions")):
        if kind == "random" and (model.get("loso") or new):
            continue  # rows of sessions trained on: only when nothing better was scored
        fig = model.get(kind) or {}
        rmse += [
            (f"{words}: RMSE vs {ref}", _number(fig, ref, "rmse")) for ref in ("truth", "labels")
        ]
        ref = "truth" if "truth" in fig else "labels"
        coverage.append((f"{words}: 95 % coverage", _number(fig, ref, "coverage_95")))
    for mode, words in MODE_WORDS:
        fig = new.get(mode) or {}
        rmse.append((f"{words}: RMSE vs truth", _number(fig, "rmse_truth")))
        coverage.append((f"{words}: 95 % coverage", _number(fig, "coverage")))
    return [(k, v) for k, v in [*rmse, *coverage] if v is not None][:limit]


def evaluation_of_run(
    metrics: dict[str, Any] | None, run: str, run_json_sha256: str
) -> tuple[dict[str, Any] | None, str | None]:
    """``metrics`` if it evaluates this very run (its name and the SHA-256 of its ``run.json``
    as evaluate recorded them); else ``None`` and why it is not quoted."""
    if metrics is None:
        return None, "no evaluation of the run (run `make evaluate`, then export again)"
    if metrics.get("run") != run:
        return None, f"the evaluation found is of run {metrics.get('run')!r}, not {run!r}"
    if metrics.get("run_json_sha256") != run_json_sha256:
        return None, (
            "the evaluation found was made from another run.json of that name (the run was "
            "trained again since): run `make evaluate`, then export again"
        )
    return metrics, None


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def render_card(meta: dict[str, Any]) -> str:
    """``card.md`` from an artifact's ``model.json`` content: purpose, data, quality, limits."""
    target, version = meta["target"], meta["version"]
    unit = meta["output"]["unit"]
    training = meta["training"]
    network = meta["network"]
    config = meta.get("config") or {}
    rig_cfg = config.get("rig", {}) if isinstance(config, dict) else {}
    rig_kind = rig_cfg.get("kind", "unknown")
    words = TARGET_WORDS.get(target, f"`{target}`")
    inputs = meta["inputs"]
    names = ", ".join(f"`{i['name']}`" for i in inputs)
    validity = meta["validity"]
    lines = [
        f"# {target} {version}: fibercal model card",
        "",
        "## What it is for",
        "",
        f"Estimates {words}, in {unit}, live on the fibre-tendon finger from {names}, with a "
        "predictive standard deviation. Load it on the rig with "
        f"`LiveEstimator.load('models/{target}/{version}')` (numpy only); `model.onnx` is the same "
        "network for other runtimes.",
        *(
            [
                "",
                "The network predicts the correction to the nominal tendon-kinematics estimate "
                "from `flexor_mm` and `extensor_mm` (`rig.features.KinematicPrior`, the rig's "
                "Table 6 geometry in `model.json` `prior`; kind `kinematics_stretch` takes each "
                "tendon's stretch out of its travel first); the estimate is that prior plus "
                f"{meta.get('correction_weight', 1.0):g} x the network (`correction_weight`: "
                "what carried to the held-out sessions). `model.onnx` holds the network alone: "
                "add the prior and the weight when using it.",
            ]
            if meta.get("prior")
            else []
        ),
        "",
        "## What data it saw",
        "",
        f"Training run `{training['run']}`, fold `{training['fold']}`: "
        f"{_fmt(training.get('n_train', '?'))} rows from {len(training.get('sessions', []))} "
        f"session(s) ({', '.join(training.get('sessions', [])) or 'unknown'}), recorded on "
        f"`rig={rig_kind}`"
        + (" (the digital twin, not the real finger)" if rig_kind == "twin" else "")
        + f". Split protocol of the run: `{_split_kind(training.get('split'))}`. "
        f"The SHA-256 of each of the {len(training.get('training_files', {}))} training files is "
        "in `model.json` (`training.training_files`).",
        "",
        "| input | unit | training range |",
        "|---|---|---|",
        *(
            f"| `{i['name']}` | {i['unit']} | {i['train_min']:.4g} to {i['train_max']:.4g} |"
            for i in inputs
        ),
        "",
        "## How good it is",
        "",
    ]
    headline = headline_metrics(meta["metrics"].get("evaluation"), target)
    if headline:
        lines += [
            f"From the evaluation of run `{training['run']}` (`metrics.evaluation` in "
            "`model.json`; RMSE in the target's unit, coverage the share of rows inside the "
            "95 % interval):",
            "",
            f"| figure | value ({unit} or share) |",
            "|---|---|",
            *(f"| {label} | {value:.4g} |" for label, value in headline),
        ]
    else:
        why = meta["metrics"].get("not_evaluated") or "the evaluation holds no figure of it"
        lines.append(f"**Not evaluated**: {why}. Do not trust it before it is.")
    noise = meta["metrics"].get("training", {}).get("noise_std")
    lines += [
        "",
        f"Bayesian regularisation kept {_fmt(network.get('gamma'))} effective parameters of "
        f"{network.get('n_parameters')} ({network.get('hidden_units')} hidden tanh units)"
        + (
            f"; the fitted noise level is {noise:.3g} {unit} (1 sd)."
            if isinstance(noise, float)
            else "."
        ),
        "",
        "## Limits",
        "",
        f"- Only valid inside the training ranges above (up to "
        f"{100 * validity['range_margin_fraction']:.0f} % of each range outside them, with a "
        "widened std); beyond that the estimator flags the result invalid.",
        f"- Inputs older than {validity['stale_after_s']} s, or NaN, give an invalid result.",
        "- The intensity ratio is taken against I0 at the rest pose: re-zero "
        "(`front_end.rezero`) at the rest pose whenever the fibre, LED or pre-tension changes.",
        "- Loading and unloading differ (viscoelastic hysteresis) and pre-tension differs per "
        "session: accuracy on an unseen session is the leave-one-session-out figure, not the "
        "random-split one.",
    ]
    if rig_kind == "twin":
        lines.append(
            "- Trained on the digital twin: check it against camera labels on the real rig "
            "before closing a loop on it."
        )
    lines += [
        "",
        f"fibercal {meta['software_version']}, artifact schema {meta['schema_version']}, "
        f"created {meta.get('created', '?')}.",
        "",
    ]
    return "\n".join(lines)


def _split_kind(split: Any) -> str:
    """The run's split kind, whether run.json stores the split node or just its kind."""
    if isinstance(split, dict):
        return str(split.get("kind", "?"))
    return str(split) if split else "?"
