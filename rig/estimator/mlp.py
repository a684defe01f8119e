"""The trained Bayesian-regularised MLP in numpy alone, and its parameter file.

:func:`mlp_predict_numpy` evaluates a trained network's arrays (mean and MacKay std; from
``BayesianRegularizedMLP.to_params``, :mod:`pipeline.train.brnn`) so the rig runs without torch;
:class:`PreparedMLP`, :class:`BlockMLP` and :class:`StackedMLP` are its per-call layouts and
:func:`native_evaluate` the compiled pass (``_native.c``). :func:`save_params` and
:func:`load_params` store them as ``.npz`` that loads with ``allow_pickle=False``.
See docs/design.md §6 and docs/artifacts.md ("The scalar fast path").
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

try:  # the compiled network pass and last step (_native.c here), built at install; optional
    import rig.estimator._native as NATIVE
except ImportError:  # no compiler at install: the numpy layouts below give the same numbers
    NATIVE = None

#: Keys of a parameter dict (:meth:`BayesianRegularizedMLP.to_params`).
PARAM_KEYS = (
    "hidden_units",
    "multi_output",
    "W1",
    "b1",
    "W2",
    "b2",
    "beta",
    "covariance",
    "x_min",
    "x_max",
    "y_min",
    "y_max",
)


def n_parameters(n_features: int, hidden_units: int) -> int:
    """Return the number of weights and biases of the network.

    Here, beside the network it counts, so the train stage checks its row counts before any
    fit without importing torch (:mod:`pipeline.train.brnn` re-exports it).

    Parameters
    ----------
    n_features : int
        Number of inputs ``d``.
    hidden_units : int
        Number of tanh hidden units ``h``; 0 means the linear model ``w'x + b``.

    Returns
    -------
    int
        ``h (d + 1) + h + 1`` for ``h > 0``, else ``d + 1``.
    """
    if hidden_units == 0:
        return n_features + 1
    return hidden_units * (n_features + 1) + hidden_units + 1


def save_params(path: str | os.PathLike[str], params: dict[str, Any]) -> Path:
    """Write a parameter dict as an uncompressed ``.npz`` of plain float/int/bool arrays."""
    missing = [k for k in PARAM_KEYS if k not in params]
    if missing:
        raise ValueError(f"{path}: parameter dict lacks {missing}")
    path = Path(path)
    arrays = {k: np.asarray(params[k]) for k in PARAM_KEYS}
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def load_params(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a parameter file written by :func:`save_params` (never unpickles).

    Raises
    ------
    ValueError
        Naming the file and the missing or malformed array.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable parameter file ({exc})") from exc
    missing = [k for k in PARAM_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    params: dict[str, Any] = {k: arrays[k].astype(np.float64) for k in PARAM_KEYS[2:]}
    params["hidden_units"] = int(arrays["hidden_units"])
    params["multi_output"] = bool(arrays["multi_output"])
    return params


def mlp_predict_numpy(
    x: np.ndarray, params: dict[str, Any], return_std: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Predict with a parameter dict from :meth:`BayesianRegularizedMLP.to_params`.

    Pure numpy, so a live estimator can run without torch.

    Parameters
    ----------
    x : array of shape (n_samples, n_features)
        Raw (unscaled) inputs.
    params : dict
        Output of :meth:`BayesianRegularizedMLP.to_params`.
    return_std : bool, default=False
        Also return the predictive standard deviation.

    Returns
    -------
    mean : ndarray of shape (n_samples,) or (n_samples, n_outputs)
    std : ndarray of the same shape, only if ``return_std``
    """
    x = np.asarray(x, dtype=np.float64)
    x_min, x_max = params["x_min"], params["x_max"]
    xs = 2.0 * (x - x_min) / (x_max - x_min) - 1.0
    h = int(params["hidden_units"])
    n = xs.shape[0]
    means, stds = [], []
    for k in range(len(params["b2"])):
        w1, b1, w2, b2 = params["W1"][k], params["b1"][k], params["W2"][k], params["b2"][k]
        if h == 0:
            out = xs @ w2 + b2
            grad = np.hstack([xs, np.ones((n, 1))])
        else:
            act = np.tanh(xs @ w1.T + b1)
            out = act @ w2 + b2
            delta = w2 * (1.0 - act * act)
            d_w1 = (delta[:, :, None] * xs[:, None, :]).reshape(n, -1)
            grad = np.hstack([d_w1, delta, act, np.ones((n, 1))])
        half_range = 0.5 * (params["y_max"][k] - params["y_min"][k])
        means.append((out + 1.0) * half_range + params["y_min"][k])
        if return_std:
            var = 0.5 / params["beta"][k] + np.einsum(
                "np,pq,nq->n", grad, params["covariance"][k], grad
            )
            stds.append(np.sqrt(var) * half_range)
    mean = np.stack(means, axis=1)
    std = np.stack(stds, axis=1) if return_std else None
    if not params["multi_output"]:
        mean = mean[:, 0]
        std = std[:, 0] if std is not None else None
    return (mean, std) if return_std else mean


_dot, _tanh, _square, _matmul = np.dot, np.tanh, np.square, np.matmul


# --------------------------------------------------------------------------------------------
# A single-output trainbr network laid out for the live loop: one call in microseconds.
#
# :func:`mlp_predict_numpy` is written for clarity on batches; :class:`PreparedMLP` does
# the same arithmetic (mean and MacKay variance, scaled space) on arrays prepared once:
#
# * the parameter covariance is permuted so that unit ``i``'s ``(w_i1..w_id, b_i)`` come
#   together, followed by the output weights and the output bias, and ``w2`` is folded into
#   it (``delta = w2 (1 - act^2)``): the hidden-layer gradient is then ``(1 - act^2) x [xs, 1]``,
#   written by one matmul ``[1, act^2] @ [z; -z]`` straight into the gradient buffer;
# * a row ``[0.., w2, b2]`` appended to the covariance gives the network output in the same
#   matrix-vector product as ``C g``;
# * the mapminmax scaling ``xs = A [x, 1]`` is folded into the hidden weights and the covariance
#   (``g_scaled = B g_raw`` with ``B = blockdiag(I_h (x) A, I)``, so ``C_raw = B' C B``), so the
#   caller writes the raw inputs, with no arithmetic in Python.
#
# One evaluation is six small numpy calls on preallocated contiguous buffers. The caller writes
# the raw inputs into ``z[:d]`` and their negatives into ``z_neg[:d]`` and calls
# :meth:`PreparedMLP.evaluate`; :meth:`PreparedMLP.rows` does it for many scaled rows at once
# (in the original coordinates). Both agree with ``mlp_predict_numpy`` to rounding. Numpy only.


class PreparedMLP:
    """Preallocated buffers and permuted covariance of one single-output network."""

    def __init__(self, p: dict[str, Any]) -> None:
        d = int(np.asarray(p["x_min"]).size)
        h = int(p["hidden_units"])
        self.d, self.h = d, h
        self.lo = [float(v) for v in p["x_min"]]
        self.span = [float(hi - lo) for lo, hi in zip(p["x_min"], p["x_max"], strict=True)]
        y_min, y_max = float(p["y_min"][0]), float(p["y_max"][0])
        self.y_min, self.half = y_min, 0.5 * (y_max - y_min)
        self.noise_var = 0.5 / float(p["beta"][0])
        cov = np.asarray(p["covariance"][0], dtype=np.float64)
        n_p = cov.shape[0]
        w2 = np.asarray(p["W2"][0], dtype=np.float64)
        b2 = float(p["b2"][0])
        if h == 0:
            # Linear: the gradient [xs, 1] is the augmented input itself.
            perm, scale = np.arange(n_p), np.ones(n_p)
            mean_row = np.append(w2, b2)
        else:
            perm_l: list[int] = []
            scale_l: list[float] = []
            for i in range(h):
                perm_l += [i * d + j for j in range(d)] + [h * d + i]
                scale_l += [float(w2[i])] * (d + 1)
            perm_l += [*range(h * d + h, h * d + 2 * h), n_p - 1]
            scale_l += [1.0] * (h + 1)
            perm, scale = np.array(perm_l), np.array(scale_l)
            mean_row = np.zeros(n_p)
            mean_row[h * (d + 1) : h * (d + 1) + h] = w2
            mean_row[-1] = b2
        cov_p = cov[np.ix_(perm, perm)] * scale[:, None] * scale[None, :]
        self.cov_ext = np.ascontiguousarray(np.vstack([cov_p, mean_row]))
        # Raw-input form: z = a_aff @ [x, 1] is mapminmax; B maps raw gradients to scaled ones.
        a_aff = np.eye(d + 1)
        a_aff[:d, :d] = np.diag([2.0 / s for s in self.span])
        a_aff[:d, d] = [-2.0 * lo / s - 1.0 for lo, s in zip(self.lo, self.span, strict=True)]
        b_map = np.eye(n_p)
        for i in range(h if h else 1):
            b_map[i * (d + 1) : (i + 1) * (d + 1), i * (d + 1) : (i + 1) * (d + 1)] = a_aff
        self.cov_raw = np.ascontiguousarray(np.vstack([b_map.T @ cov_p @ b_map, mean_row @ b_map]))
        self.g = np.ones(n_p)
        self.cg = np.empty(n_p + 1)
        self.cg_head = self.cg[:n_p]
        self.zz = np.ones((2, d + 1))
        self.zz[1] = -1.0
        self.z, self.z_neg = self.zz[0], self.zz[1]
        if h > 0:
            w1 = np.asarray(p["W1"][0], dtype=np.float64)
            self.w1b = np.ascontiguousarray(np.hstack([w1, np.asarray(p["b1"][0])[:, None]]))
            self.w1b_raw = np.ascontiguousarray(self.w1b @ a_aff)
            self.pre = np.empty(h)
            self.gw = self.g[: h * (d + 1)].reshape(h, d + 1)
            self.act = self.g[h * (d + 1) : h * (d + 1) + h]
            self.one_sq = np.ones((h, 2))
            self.sq = self.one_sq[:, 1]
        else:
            self.z = self.g  # written in place: the gradient

    def evaluate(self) -> tuple[float, float]:
        """``(output, variance)`` in scaled output space for the raw inputs in ``z``/``z_neg``."""
        # Outputs passed positionally: ufunc keyword parsing costs more than the arithmetic.
        if self.h:
            _dot(self.w1b_raw, self.z, self.pre)
            _tanh(self.pre, self.act)
            _square(self.act, self.sq)
            _dot(self.one_sq, self.zz, self.gw)
        cg, g = self.cg, self.g
        _dot(self.cov_raw, g, cg)
        return float(cg[-1]), self.noise_var + float(g.dot(self.cg_head))

    def rows(self, xs: np.ndarray, chunk: int = 8192) -> tuple[np.ndarray, np.ndarray]:
        """Scaled-space outputs and variances of many scaled rows ``(n, d)``."""
        n = xs.shape[0]
        out, var = np.empty(n), np.empty(n)
        for a in range(0, n, chunk):
            z = np.hstack([xs[a : a + chunk], np.ones((min(chunk, n - a), 1))])
            if self.h:
                act = np.tanh(z @ self.w1b.T)
                gw = ((1.0 - act * act)[:, :, None] * z[:, None, :]).reshape(len(z), -1)
                g = np.hstack([gw, act, np.ones((len(z), 1))])
            else:
                g = z
            cg = g @ self.cov_ext.T
            out[a : a + chunk] = cg[:, -1]
            var[a : a + chunk] = self.noise_var + np.einsum("np,np->n", g, cg[:, :-1])
        return out, var


def native_evaluate(
    kernels: list[PreparedMLP], columns: list[list[int]], n_inputs: int
) -> Callable[[Any], tuple[float, ...]] | None:
    """The compiled pass of ``kernels`` on a shared input tuple, or None without the extension.

    ``evaluate(values)`` reads network ``i``'s inputs at ``columns[i]`` of ``values`` (a tuple
    of ``n_inputs`` finite numbers) and returns ``(output_0, variance_0, output_1, ...)`` in
    scaled output space, the variance with the noise term: :meth:`PreparedMLP.evaluate`'s
    numbers, in one C call instead of six numpy calls per network.
    """
    if NATIVE is None:
        return None
    specs = [
        (k.w1b_raw if k.h else None, k.cov_raw, list(cols), k.noise_var)
        for k, cols in zip(kernels, columns, strict=True)
    ]
    return NATIVE.Networks(specs, int(n_inputs)).evaluate


def _check_stackable(layout: str, kernels: list[PreparedMLP], columns: list[list[int]]) -> None:
    if not kernels or len(kernels) != len(columns):
        raise ValueError(f"{layout}: one column list per network, at least one network")
    if any(k.h == 0 for k in kernels):
        raise ValueError(f"{layout}: linear networks (hidden_units=0) are not stacked")


class StackedMLP:
    """Several :class:`PreparedMLP` networks evaluated in one pass over a shared input vector.

    Each network reads some of the ``n_union`` shared inputs (``columns[k]``: which, in its own
    order). Its prepared raw-input weights and covariance are scattered into a common layout
    (every network as if it took all shared inputs, unused ones with zero weight and zero
    covariance; hidden layers padded to the widest with zero units), so the whole bank is a
    handful of numpy calls however many targets it holds: one matrix-vector product for every
    hidden layer, one ``tanh``, one batched product with the stacked covariances. The caller
    writes the raw inputs into ``z[:n_union]`` (``z[n_union]`` is the constant 1) and calls
    :meth:`evaluate`. Every input must be finite: a zero weight times NaN is NaN, so one
    non-finite input would reach every network. Networks need ``hidden_units > 0``.
    """

    def __init__(self, kernels: list[PreparedMLP], columns: list[list[int]], n_union: int) -> None:
        _check_stackable("StackedMLP", kernels, columns)
        n_k, u = len(kernels), int(n_union)
        h_max = max(k.h for k in kernels)
        # The gradient [gw | act | 1] gets one more constant 1 whose covariance entry is the
        # noise variance, so g' C g is the whole predictive variance.
        n_p = h_max * (u + 1) + h_max + 2
        self.n, self.h, self.n_p = n_k, h_max, n_p
        w_all = np.zeros((n_k * h_max, u + 1))
        cov = np.zeros((n_k, n_p + 1, n_p))
        for i, (k, cols) in enumerate(zip(kernels, columns, strict=True)):
            if len(cols) != k.d or not all(0 <= c < u for c in cols):
                raise ValueError(f"StackedMLP: network {i} takes {k.d} inputs, columns {cols}")
            union_col = [*cols, u]  # its inputs, then the bias column
            w_all[i * h_max : i * h_max + k.h][:, union_col] = k.w1b_raw
            # Its gradient's places in the common layout: [gw (h_max, u+1) | act (h_max) | 1].
            where = [j * (u + 1) + c for j in range(k.h) for c in union_col]
            where += [h_max * (u + 1) + j for j in range(k.h)] + [n_p - 2]
            cov[i][np.ix_([*where, n_p], where)] = k.cov_raw
            cov[i][n_p - 1, n_p - 1] = k.noise_var
        self.w_all = w_all
        self.cov = cov
        self.zz = np.ones((2, u + 1))
        self.zz[1] = -1.0
        self.z, self.z_neg = self.zz[0], self.zz[1]
        self.g = np.ones((n_k, n_p))
        self.gw = self.g[:, : h_max * (u + 1)].reshape(n_k, h_max, u + 1)
        self.act = self.g[:, h_max * (u + 1) : h_max * (u + 1) + h_max]
        self.one_sq = np.ones((n_k, h_max, 2))
        self.sq = self.one_sq[:, :, 1]
        self.pre = np.empty(n_k * h_max)
        self.pre_k = self.pre.reshape(n_k, h_max)
        self.cg = np.empty((n_k, n_p + 1, 1))
        self.g_col = self.g[:, :, None]
        self.g_row = self.g[:, None, :]
        self.cg_head = self.cg[:, :n_p, :]
        self.gcg = np.empty((n_k, 1, 1))
        self.out, self.var = self.cg[:, -1, 0], self.gcg[:, 0, 0]

    def evaluate(self) -> tuple[list[float], list[float]]:
        """Every network's ``(output, variance)`` in scaled output space, as float lists."""
        _dot(self.w_all, self.z, self.pre)
        _tanh(self.pre_k, self.act)
        _square(self.act, self.sq)
        # gw = (1 - act^2) [x, 1] for every unit of every network, in one product.
        _matmul(self.one_sq, self.zz, self.gw)
        _matmul(self.cov, self.g_col, self.cg)
        _matmul(self.g_row, self.cg_head, self.gcg)
        return self.out.tolist(), self.var.tolist()


class BlockMLP:
    """Several :class:`PreparedMLP` networks on shared inputs in one block-diagonal pass.

    The same numbers as :class:`StackedMLP` (and the same interface: the raw inputs in
    ``z[:n_union]``, their negatives in ``z_neg[:n_union]``, then :meth:`evaluate`), laid out
    so that every numpy call works on one contiguous array: every network's hidden units in one
    column (one product, one ``tanh``, one gradient product), every gradient in one vector ``G``
    (``[gw of every unit | act of every unit | one 1 per network]``) and every covariance in one
    block-diagonal matrix, so ``C G``, ``G * C G`` and the per-network sums are three calls.
    The dense block-diagonal product grows with the square of the number of networks: it is
    the layout for the few networks a bank's scalar path evaluates; for many, use
    :class:`StackedMLP`. Networks need ``hidden_units > 0``; every input must be finite.
    """

    def __init__(self, kernels: list[PreparedMLP], columns: list[list[int]], n_union: int) -> None:
        _check_stackable("BlockMLP", kernels, columns)
        n_k, u = len(kernels), int(n_union)
        units = sum(k.h for k in kernels)
        n_gw = units * (u + 1)
        n = n_gw + units + n_k  # the gradient vector G
        self.n = n_k
        w_all = np.zeros((units, u + 1))
        cov = np.zeros((n + n_k, n))  # C G, then every network's mean row
        member = np.zeros((n_k, n))
        off = 0
        for i, (k, cols) in enumerate(zip(kernels, columns, strict=True)):
            if len(cols) != k.d or not all(0 <= c < u for c in cols):
                raise ValueError(f"BlockMLP: network {i} takes {k.d} inputs, columns {cols}")
            union_col = [*cols, u]  # its inputs, then the bias column
            w_all[off : off + k.h][:, union_col] = k.w1b_raw
            # Its gradient's places in G (PreparedMLP's order: each unit's inputs and bias,
            # the activations, the output bias's 1).
            where = [(off + j) * (u + 1) + c for j in range(k.h) for c in union_col]
            where += [n_gw + off + j for j in range(k.h)] + [n_gw + units + i]
            n_p = len(where)
            cov[np.ix_(where, where)] = k.cov_raw[:n_p]
            cov[n + i, where] = k.cov_raw[n_p]
            # G's 1 times the noise variance on the diagonal: g' C g is the whole variance.
            cov[n_gw + units + i, n_gw + units + i] += k.noise_var
            member[i, where] = 1.0
            off += k.h
        self.w_all, self.cov, self.member = w_all, cov, member
        self.zz = np.ones((2, u + 1))
        self.zz[1] = -1.0
        self.z, self.z_neg = self.zz[0], self.zz[1]
        self.g = np.ones(n)
        self.gw = self.g[:n_gw].reshape(units, u + 1)
        self.act = self.g[n_gw : n_gw + units]
        self.one_sq = np.ones((units, 2))
        self.sq = self.one_sq[:, 1]
        self.pre = np.empty(units)
        # C G (with the means after it) and the variances side by side: one tolist reads both.
        self.buf = np.empty(n + 2 * n_k)
        self.cg, self.cg_head = self.buf[: n + n_k], self.buf[:n]
        self.var, self.tail = self.buf[n + n_k :], self.buf[n:]
        self.prod = np.empty(n)

        self.evaluate = self._make_evaluate()

    def _make_evaluate(self) -> Any:
        """``evaluate()``: every network's ``(output, variance)`` in scaled output space, as float
        lists; the buffers' methods bound once (attribute look-ups are a tenth of a call)."""
        w_dot, z, pre, act, sq = self.w_all.dot, self.z, self.pre, self.act, self.sq
        sq_dot, zz, gw = self.one_sq.dot, self.zz, self.gw
        cov_dot, g, cg, cg_head, prod = self.cov.dot, self.g, self.cg, self.cg_head, self.prod
        member_dot, var, tail_list, n = self.member.dot, self.var, self.tail.tolist, self.n
        multiply = np.multiply

        def evaluate() -> tuple[list[float], list[float]]:
            w_dot(z, pre)
            _tanh(pre, act)
            _square(act, sq)
            # gw = (1 - act^2) [x, 1] for every unit of every network, in one product.
            sq_dot(zz, gw)
            cov_dot(g, cg)
            multiply(g, cg_head, prod)
            member_dot(prod, var)
            tail = tail_list()
            return tail[:n], tail[n:]

        return evaluate
