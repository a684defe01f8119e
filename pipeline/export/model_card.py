"""The model card (``card.md``) of an artifact and the headline figures ``make models`` shows.

The evaluation's ``metrics.json`` has no fixed structure here: :func:`headline_metrics` walks it
and picks the error figures (RMSE, MAE, max error, R, coverage) that belong to one target, so the
card and the listing show them whatever the nesting, and say so plainly when there are none.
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

#: Leaf keys taken as headline figures, in display order.
METRIC_KEYS = ("rmse", "mae", "max_error", "max_abs_error", "r", "r2", "coverage")

_TARGET_SUFFIXES = (("_deg", "deg"), ("_mm", "mm"), ("_n", "N"), ("_s", "s"), ("_v", "V"))


def unit_of(name: str) -> str:
    """Unit from a name's suffix (``theta_total_deg`` -> ``deg``, ``force_n`` -> ``N``)."""
    for suffix, unit in _TARGET_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return "1"


def _metric_key(key: str) -> str | None:
    """Which headline figure a leaf key is (``rmse``, ``rmse_deg``, ``test_mae`` ...), if any."""
    k = key.lower()
    tokens = k.split("_")
    if tokens[0] in ("std", "n"):  # a spread or a count of a figure, not the figure
        return None
    for name in METRIC_KEYS:
        if name == "r":
            if k in ("r", "pearson_r", "r_value"):
                return name
        elif k == name or ("_" in name and name in k) or name in tokens:
            return name
    return None


def headline_metrics(
    metrics: Any, target: str, limit: int = 8, _path: tuple[str, ...] = ()
) -> list[tuple[str, float]]:
    """``(label, value)`` pairs of the error figures for ``target`` found in ``metrics``.

    A figure counts when its key is one of :data:`METRIC_KEYS` (or ends in ``_rmse`` ...) and
    its path mentions ``target``, or mentions no target at all. Labels are the path without the
    target (``"random/rmse"``). RMSE first, then the order found; at most ``limit``.

    Examples
    --------
    >>> headline_metrics({"theta_total_deg": {"loso": {"rmse": 5.7}}, "force_n": {"rmse": 1}},
    ...                  "theta_total_deg")
    [('loso/rmse', 5.7)]
    >>> headline_metrics({"random": {"theta_total_deg": {"mae_deg": 0.9, "rmse_deg": 1.2,
    ...                   "n_rows": 300}}}, "theta_total_deg")
    [('random/rmse_deg', 1.2), ('random/mae_deg', 0.9)]
    """
    found: list[tuple[str, float]] = []

    def walk(node: Any, path: tuple[str, ...]) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, (*path, str(k)))
        elif isinstance(node, list):
            for i, v in enumerate(node):
                # A list of records: label an item by its name-like field when it has one.
                label = str(i)
                if isinstance(v, dict):
                    label = str(v.get("name") or v.get("fold") or v.get("split") or i)
                    if v.get("target") not in (None, target):
                        continue
                walk(v, (*path, label))
        elif isinstance(node, int | float) and not isinstance(node, bool) and path:
            name = _metric_key(path[-1])
            if name is None or not math.isfinite(float(node)):
                return
            mentions = [p for p in path if p in TARGET_WORDS or p == target]
            if mentions and target not in mentions:
                return
            label = "/".join(p for p in path if p != target and p not in ("targets", "metrics"))
            found.append((label, float(node)))

    walk(metrics, _path)
    found.sort(key=lambda item: 0 if "rmse" in item[0].split("/")[-1].lower() else 1)
    return found[:limit]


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
            "From the evaluation (`metrics.evaluation` in `model.json`):",
            "",
            "| figure | value |",
            "|---|---|",
            *(f"| {label} | {value:.4g} |" for label, value in headline),
        ]
    else:
        lines.append(
            "**Not evaluated**: no evaluation metrics were found for this run (run "
            "`make evaluate` and export again before trusting it)."
        )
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
