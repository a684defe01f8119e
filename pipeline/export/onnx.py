"""The exported network as an ONNX graph: mean and MacKay predictive std, in float64.

Built node by node with :mod:`onnx.helper` from the parameter dict
:func:`rig.estimator.mlp.mlp_predict_numpy` evaluates, with the same arithmetic; a calibrated
version's graph adds the prior, the weight and the session curve. The graph's arithmetic and its
inputs and outputs: docs/artifacts.md (ONNX of a base version, of a calibrated version).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import onnx

# onnx is imported where a graph is built (a second of start-up): an export refused before its
# first artifact, and every other stage that imports the export package, never needs it.

#: ONNX opset and IR version: old enough for onnxruntime >= 1.17, new enough for ReduceSum axes
#: as an input.
OPSET = 17
IR_VERSION = 8


def _const(name: str, value: Any) -> onnx.TensorProto:
    from onnx import numpy_helper

    return numpy_helper.from_array(np.asarray(value, dtype=np.float64), name)


def build_onnx_model(
    params: dict[str, Any],
    input_names: list[str],
    metadata: dict[str, str] | None = None,
    check: bool = True,
) -> onnx.ModelProto:
    """ONNX model computing ``mean`` and ``std`` of a single-output network.

    Parameters
    ----------
    params
        A parameter dict (:meth:`pipeline.train.brnn.BayesianRegularizedMLP.to_params`), one output.
    input_names
        Names of the input columns, recorded in the graph's doc string and metadata.
    metadata
        Extra ``metadata_props`` (target, version, ...).
    check
        Run ``onnx.checker`` (full) on it; off for a graph built into another one.

    Raises
    ------
    ValueError
        For a multi-output parameter dict, or input names that do not match the weights.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    if params["multi_output"] or np.asarray(params["b2"]).size != 1:
        raise ValueError("ONNX export: one output network per artifact")
    d = int(np.asarray(params["x_min"]).size)
    if len(input_names) != d:
        raise ValueError(f"ONNX export: {len(input_names)} input names for {d} network inputs")
    h = int(params["hidden_units"])
    y_min = float(np.ravel(params["y_min"])[0])
    half = 0.5 * (float(np.ravel(params["y_max"])[0]) - y_min)
    cov = np.asarray(params["covariance"], dtype=np.float64)[0]
    w2 = np.asarray(params["W2"], dtype=np.float64)[0]
    inits = [
        _const("x_min", params["x_min"]),
        _const("x_range", np.asarray(params["x_max"]) - np.asarray(params["x_min"])),
        _const("two", 2.0),
        _const("one", 1.0),
        _const("b2", np.ravel(params["b2"])[0]),
        _const("half_range", half),
        _const("y_min", y_min),
        _const("noise_var", 0.5 / float(np.ravel(params["beta"])[0])),
        _const("C_aa", cov[:-1, :-1]),
        _const("c_a2", 2.0 * cov[:-1, -1]),
        _const("c_11", cov[-1, -1]),
        numpy_helper.from_array(np.array([1], dtype=np.int64), "axis1"),
    ]
    nodes = [
        helper.make_node("Sub", ["x", "x_min"], ["x_c"]),
        helper.make_node("Mul", ["two", "x_c"], ["x_2"]),
        helper.make_node("Div", ["x_2", "x_range"], ["x_r"]),
        helper.make_node("Sub", ["x_r", "one"], ["xs"]),
    ]
    if h == 0:
        inits.append(_const("w2", w2))
        nodes += [
            helper.make_node("MatMul", ["xs", "w2"], ["lin"]),
            helper.make_node("Add", ["lin", "b2"], ["out"]),
            helper.make_node("Identity", ["xs"], ["a"]),
        ]
    else:
        inits += [
            _const("W1T", np.asarray(params["W1"], dtype=np.float64)[0].T),
            _const("b1", np.asarray(params["b1"], dtype=np.float64)[0]),
            _const("w2", w2),
            numpy_helper.from_array(np.array([2], dtype=np.int64), "axis2"),
            numpy_helper.from_array(np.array([0, h * d], dtype=np.int64), "dw1_shape"),
        ]
        nodes += [
            helper.make_node("MatMul", ["xs", "W1T"], ["pre0"]),
            helper.make_node("Add", ["pre0", "b1"], ["pre"]),
            helper.make_node("Tanh", ["pre"], ["act"]),
            helper.make_node("MatMul", ["act", "w2"], ["lin"]),
            helper.make_node("Add", ["lin", "b2"], ["out"]),
            helper.make_node("Mul", ["act", "act"], ["act2"]),
            helper.make_node("Sub", ["one", "act2"], ["dtanh"]),
            helper.make_node("Mul", ["w2", "dtanh"], ["delta"]),
            helper.make_node("Unsqueeze", ["delta", "axis2"], ["delta_3"]),
            helper.make_node("Unsqueeze", ["xs", "axis1"], ["xs_3"]),
            helper.make_node("Mul", ["delta_3", "xs_3"], ["dw1_3"]),
            helper.make_node("Reshape", ["dw1_3", "dw1_shape"], ["dw1"]),
            helper.make_node("Concat", ["dw1", "delta", "act"], ["a"], axis=1),
        ]
    nodes += [
        helper.make_node("Add", ["out", "one"], ["out1"]),
        helper.make_node("Mul", ["out1", "half_range"], ["out_h"]),
        helper.make_node("Add", ["out_h", "y_min"], ["mean"]),
        helper.make_node("MatMul", ["a", "C_aa"], ["aC"]),
        helper.make_node("Mul", ["aC", "a"], ["aCa"]),
        helper.make_node("ReduceSum", ["aCa", "axis1"], ["quad_aa"], keepdims=0),
        helper.make_node("MatMul", ["a", "c_a2"], ["quad_a1"]),
        helper.make_node("Add", ["quad_aa", "quad_a1"], ["quad_a"]),
        helper.make_node("Add", ["quad_a", "c_11"], ["weight_var"]),
        helper.make_node("Add", ["weight_var", "noise_var"], ["var"]),
        helper.make_node("Sqrt", ["var"], ["std_s"]),
        helper.make_node("Mul", ["std_s", "half_range"], ["std"]),
    ]
    graph = helper.make_graph(
        nodes,
        "fibercal_trainbr_mlp",
        [helper.make_tensor_value_info("x", TensorProto.DOUBLE, ["N", d])],
        [
            helper.make_tensor_value_info("mean", TensorProto.DOUBLE, ["N"]),
            helper.make_tensor_value_info("std", TensorProto.DOUBLE, ["N"]),
        ],
        initializer=inits,
        doc_string="x columns: " + ", ".join(input_names),
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="fibercal",
        ir_version=IR_VERSION,
    )
    props = {"inputs": ",".join(input_names), **(metadata or {})}
    helper.set_model_props(model, {str(k): str(v) for k, v in props.items()})
    if check:
        onnx.checker.check_model(model, full_check=True)
    return model


def write_onnx(
    path: str | os.PathLike[str],
    params: dict[str, Any],
    input_names: list[str],
    metadata: dict[str, str] | None = None,
) -> Path:
    """Build the ONNX model (:func:`build_onnx_model`) and write it to ``path``."""
    path = Path(path)
    path.write_bytes(build_onnx_model(params, input_names, metadata).SerializeToString())
    return path


def onnx_predict(path: str | os.PathLike[str], x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, std)`` of an exported ONNX file under onnxruntime (one CPU thread)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    mean, std = sess.run(["mean", "std"], {"x": np.ascontiguousarray(x, dtype=np.float64)})
    return mean, std


# --------------------------------------------------------------------------------------------
# A session-calibrated version: the whole estimate in the graph.


class OnnxUnsupported(ValueError):
    """A part of an estimate that this ONNX graph cannot express exactly; says which."""


def _interp(g: _Graph, u: str, xp: Any, fp: Any, name: str) -> str:
    """``np.interp(u, xp, fp)`` (clamped at both ends) as ``fp[0] + sum_s slope_s clip(u -
    xp_s, 0, dx_s)``; ``fp`` of shape ``(n,)`` gives ``(N,)``, ``(n, m)`` gives ``(N, m)``."""
    xp = np.asarray(xp, np.float64)
    fp = np.asarray(fp, np.float64)
    dx = np.diff(xp)
    if xp.ndim != 1 or xp.size < 2 or not np.all(dx > 0) or not np.all(np.isfinite(xp)):
        raise OnnxUnsupported(f"{name}: the table's abscissae are not strictly increasing")
    slopes = np.diff(fp, axis=0) / (dx if fp.ndim == 1 else dx[:, None])
    u2 = g.node("Unsqueeze", [u, g.const(np.array([1], np.int64), np.int64)])
    seg = g.node("Min", [g.node("Max", [g.node("Sub", [u2, g.const(xp[:-1])]), g.zero]),
                         g.const(dx)])  # fmt: skip
    return g.node("Add", [g.node("MatMul", [seg, g.const(slopes)]), g.const(fp[0])])


class _Graph:
    """Nodes and initializers of one graph, each value with a fresh name."""

    def __init__(self) -> None:
        from onnx import helper

        self.helper = helper
        self.nodes: list[Any] = []
        self.inits: list[Any] = []
        self._n = 0
        self._zero: str | None = None

    @property
    def zero(self) -> str:
        if self._zero is None:
            self._zero = self.const(0.0)
        return self._zero

    def name(self) -> str:
        self._n += 1
        return f"v{self._n}"

    def const(self, value: Any, dtype: Any = np.float64) -> str:
        from onnx import numpy_helper

        name = self.name()
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def node(self, op: str, inputs: list[str], out: str | None = None, **attrs: Any) -> str:
        out = out or self.name()
        self.nodes.append(self.helper.make_node(op, inputs, [out], **attrs))
        return out

    def column(self, x: str, j: int) -> str:
        return self.node("Gather", [x, self.const(j, np.int64)], axis=1)


def _spread_table(spread: Any, joint: int) -> tuple[np.ndarray, np.ndarray]:
    """The joint-spread rule (:class:`rig.kinematics.JointSpread`) for one joint as an exact
    piecewise-linear table over the total: its ends and the totals where a joint reaches its
    stop (found by bisection), checked against the rule on a dense grid."""
    lo_t, hi_t = float(spread.lo_total), float(spread.hi_total)
    kinks = []
    for j in range(3):
        if spread(hi_t)[j] < spread.hi[j] or spread(lo_t)[j] >= spread.hi[j]:
            continue
        a, b = lo_t, hi_t
        for _ in range(200):  # to the last bit
            m = 0.5 * (a + b)
            if m in (a, b):
                break
            a, b = (m, b) if spread(m)[j] < spread.hi[j] else (a, m)
        if lo_t < b < hi_t:
            kinks.append(b)
    xp = np.array(sorted({lo_t, *kinks, hi_t}))
    fp = np.array([spread(float(t))[joint] for t in xp])
    dense = np.concatenate([np.linspace(lo_t, hi_t, 513), xp - 1e-6, xp + 1e-6])
    want = np.array([spread(float(t))[joint] for t in dense])
    if np.max(np.abs(np.interp(dense, xp, fp) - want)) > 1e-9:
        raise OnnxUnsupported("the joint spread is not piecewise linear between its stops")
    return xp, fp


def build_estimate_onnx(
    params: dict[str, Any],
    meta: dict[str, Any],
    fit: dict[str, Any] | None,
    metadata: dict[str, str] | None = None,
) -> onnx.ModelProto:
    """ONNX model of the live estimate of an artifact: ``mean`` and ``std`` as
    :class:`rig.estimator.LiveEstimator` gives them for valid inputs.

    The network (:func:`build_onnx_model`'s arithmetic), the kinematic prior (each travel's inverse
    table, the joint spread as exact piecewise-linear tables), the correction weight, the session
    shift, and the session fit ``fit`` (:class:`rig.estimator.session_calibration.SessionFit` JSON:
    the curve's hats at the clipped estimate, the loop's half-width times the direction, the
    posterior predictive std). Input ``x`` is ``(N, len(reads))`` in the order of
    :attr:`rig.estimator.LiveEstimator.reads` (the network's inputs, then what the prior and the fit
    read besides): the ``inputs`` metadata. The validity rules are not in the graph.

    Raises
    ------
    OnnxUnsupported
        Naming the part the graph cannot express.
    """
    import onnx
    from onnx import TensorProto, helper

    from rig.config import FingerConfig, from_dict
    from rig.estimator.session_calibration import SessionFit
    from rig.features import make_prior

    target = str(meta["target"])
    inputs = [str(item["name"]) for item in meta["inputs"]]
    prior = None
    if meta.get("prior"):
        finger = from_dict(FingerConfig, meta["prior"]["finger"], "prior.finger")
        prior = make_prior(str(meta["prior"]["kind"]), target, finger)
        if prior is None:
            raise OnnxUnsupported(f"prior {meta['prior']['kind']!r} does not apply to {target}")
    sfit = SessionFit.from_json(fit) if fit else None
    reads = list(dict.fromkeys([*inputs, *(prior.inputs if prior else ()),
                                *(["direction"] if sfit else [])]))  # fmt: skip
    col = {n: i for i, n in enumerate(reads)}
    weight = float(meta.get("correction_weight", 1.0)) if prior is not None else 1.0
    shift_std = 0.0 if sfit is not None else float(meta.get("session_shift_std") or 0.0)

    g = _Graph()
    x = "x"
    x_net = x
    if len(reads) > len(inputs):
        x_net = g.node("Slice", [x, g.const([0], np.int64), g.const([len(inputs)], np.int64),
                                 g.const([1], np.int64)])  # fmt: skip
    net = build_onnx_model(params, inputs, check=False)  # checked with the whole graph
    # The network's nodes and constants under their own names, fed by ``x_net``.
    rename = {"x": x_net, "mean": "net_mean", "std": "net_std"}
    for init in net.graph.initializer:
        init.name = rename.setdefault(init.name, f"net_{init.name}")
        g.inits.append(init)
    for n in net.graph.node:
        n.input[:] = [rename.setdefault(v, f"net_{v}") for v in n.input]
        n.output[:] = [rename.setdefault(v, f"net_{v}") for v in n.output]
        g.nodes.append(n)
    value, std = "net_mean", "net_std"
    # Outside the training range the std widens as the estimator's does (its recorded rule):
    # std (1 + std_widen_per_unit e), e the largest excess over the range in half-spans.
    widen = float((meta.get("validity") or {}).get("std_widen_per_unit", 10.0))
    excess = g.node("Sub", [g.node("Abs", ["net_xs"]), g.const(1.0)])
    excess = g.node("ReduceMax", [excess], axes=[1], keepdims=0)
    excess = g.node("Max", [excess, g.zero])
    factor = g.node("Add", [g.node("Mul", [excess, g.const(widen)]), g.const(1.0)])
    std = g.node("Mul", [std, factor])
    if weight != 1.0:
        w = g.const(weight)
        value, std = g.node("Mul", [w, value]), g.node("Mul", [w, std])
    if prior is not None:
        f, e = g.column(x, col[prior.inputs[0]]), g.column(x, col[prior.inputs[1]])
        if prior.stretch:
            f = g.node("Sub", [f, g.column(x, col[prior.inputs[2]])])
            e = g.node("Add", [e, g.column(x, col[prior.inputs[3]])])
        grid, f_tab, e_tab = (np.asarray(t, np.float64) for t in prior._tables)
        t_f = _interp(g, f, f_tab, grid, "the flexor's inverse table")
        t_e = _interp(g, e, e_tab, grid, "the extensor's inverse table")
        base = g.node("Mul", [g.node("Add", [t_f, t_e]), g.const(0.5)])
        if prior._joint is not None:
            xp, fp = _spread_table(prior._spread, prior._joint)
            base = _interp(g, base, xp, fp, "the joint spread")
        value = g.node("Add", [base, value])
    if shift_std > 0.0 or sfit is not None:
        var = g.node("Mul", [std, std])
        if shift_std > 0.0:
            var = g.node("Add", [var, g.const(shift_std**2)])
        if sfit is not None:
            knots = np.asarray(sfit.knots, np.float64)
            if knots.size < 2:
                raise OnnxUnsupported("a session fit of fewer than two knots")
            clipped = g.node("Min", [g.node("Max", [value, g.const(knots[0])]),
                                     g.const(knots[-1])])  # fmt: skip
            hats = _interp(g, clipped, knots, np.eye(knots.size), "the session curve's knots")
            d = g.column(x, col["direction"])
            bad = g.node("Or", [g.node("IsNaN", [d]), g.node("IsInf", [d])])
            d = g.node("Where", [bad, g.zero, d])  # as the fit: a non-finite direction is 0
            d2 = g.node("Unsqueeze", [d, g.const(np.array([1], np.int64), np.int64)])
            row = g.node("Concat", [hats, g.node("Mul", [hats, d2])], axis=1)
            w_fit = np.asarray(sfit.weights, np.float64)
            cov = np.asarray(sfit.cov, np.float64) * sfit.cov_scale**2
            quad = g.node("ReduceSum", [g.node("Mul", [g.node("MatMul", [row, g.const(cov)]), row]),
                                        g.const(np.array([1], np.int64), np.int64)],
                          keepdims=0)  # fmt: skip
            var = g.node("Add", [g.node("Add", [quad, g.const(sfit.residual_sd**2)]), var])
            value = g.node("Add", [value, g.node("MatMul", [row, g.const(w_fit)])])
        std = g.node("Sqrt", [var])
    g.node("Identity", [value], "mean")
    g.node("Identity", [std], "std")
    graph = helper.make_graph(
        g.nodes,
        "fibercal_estimate",
        [helper.make_tensor_value_info("x", TensorProto.DOUBLE, ["N", len(reads)])],
        [
            helper.make_tensor_value_info("mean", TensorProto.DOUBLE, ["N"]),
            helper.make_tensor_value_info("std", TensorProto.DOUBLE, ["N"]),
        ],
        initializer=g.inits,
        doc_string="x columns: " + ", ".join(reads),
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="fibercal",
        ir_version=IR_VERSION,
    )
    props = {"inputs": ",".join(reads), "graph": "estimate", **(metadata or {})}
    helper.set_model_props(model, {str(k): str(v) for k, v in props.items()})
    onnx.checker.check_model(model)
    return model


def write_calibrated_onnx(folder: str | os.PathLike[str], fit: dict[str, Any]) -> str:
    """Replace ``folder``'s ``model.onnx`` (a base version's files, being calibrated) by the
    calibrated estimate's graph (:func:`build_estimate_onnx`), and return the model card's
    sentence about it. Where a part cannot be expressed the base network's graph stays, one
    warning line says why, and so does the sentence."""
    import json
    import logging

    from rig.estimator.artifact import MODEL_JSON, ONNX, WEIGHTS
    from rig.estimator.mlp import load_params

    folder = Path(folder)
    meta = json.loads((folder / MODEL_JSON).read_text())
    try:
        model = build_estimate_onnx(
            load_params(folder / WEIGHTS), meta, fit,
            {"target": str(meta["target"]), "version": str(meta["version"])},
        )  # fmt: skip
    except OnnxUnsupported as exc:
        logging.getLogger(__name__).warning(
            "%s %s: model.onnx stays the base network's (%s)", meta["target"], meta["version"], exc
        )
        return (
            f"The ONNX graph is the base network's alone: {exc}, which ONNX does not express here."
        )
    (folder / ONNX).write_bytes(model.SerializeToString())
    return (
        "The ONNX graph (`model.onnx`) is the calibrated estimate: the network, the prior, the "
        "weight and the session curve, its inputs the metadata's `inputs`; the validity rules "
        "are not in it."
    )
