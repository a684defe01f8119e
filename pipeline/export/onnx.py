"""The exported network as an ONNX graph: mean and MacKay predictive std, in float64.

The graph is built node by node with :mod:`onnx.helper` from the same parameter dict
:func:`rig.mlp.mlp_predict_numpy` evaluates, and does the same arithmetic::

    xs    = 2 (x - x_min) / (x_max - x_min) - 1                  mapminmax
    act   = tanh(xs W1' + b1);  out = act w2 + b2                 network (scaled space)
    g     = [delta (x) xs, delta, act, 1],  delta = w2 (1 - act^2)    d out / d params
    var   = 1 / (2 beta) + g' C g                                 MacKay, C = (2A)^-1
    mean  = (out + 1) (y_max - y_min) / 2 + y_min;  std = sqrt(var) (y_max - y_min) / 2

The constant last entry of ``g`` is folded into the covariance blocks (``g'Cg = a'C_aa a +
2 c'a + c_11`` with ``g = [a, 1]``), so the graph needs no ones tensor. Input ``x`` is
``(N, n_inputs)`` float64 in the artifact's input order; outputs ``mean`` and ``std`` are
``(N,)``. The validity rules (training range, stale input) are not in the graph: they live in
``model.json`` and :mod:`rig.estimator`.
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
    params: dict[str, Any], input_names: list[str], metadata: dict[str, str] | None = None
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
