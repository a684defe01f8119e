"""Bayesian-regularised one-hidden-layer MLP that reproduces MATLAB's ``trainbr``.

:class:`BayesianRegularizedMLP` trains a ``tansig``/``purelin`` network with Levenberg-Marquardt
on ``F = beta E_D + alpha E_W``, re-estimating ``alpha`` and ``beta`` by the MacKay /
Foresee-Hagan evidence updates with ``trainbr.m``'s semantics; several restarts train in one
batched call and the one of highest log evidence wins; predictions carry the Gauss-Newton
predictive std. The objective, the semantics kept and changed, the cost of an epoch, the log
evidence and the references: docs/design.md §6; ``benchmarks/bench_brnn.py`` times each piece.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_consistent_length, check_is_fitted, validate_data
from threadpoolctl import threadpool_limits

from rig.estimator.mlp import mlp_predict_numpy, n_parameters

__all__ = [
    "BayesianRegularizedMLP",
    "mlp_predict_numpy",
    "n_parameters",
    "nguyen_widrow_init",
    "train_br_batch",
]

_LOG = logging.getLogger(__name__)

#: MATLAB trainbr's defaults (DESIGN §6), shared by :func:`train_br_batch` and the estimator.
EPOCHS = 1000
MU = 0.005
MU_DEC = 0.1
MU_INC = 10.0
MU_MAX = 1e10
MIN_GRAD = 1e-7

# trainbr.m clamps mu from below so that mu_dec can never drive it to exactly zero.
_MU_FLOOR = 1e-20
_DTYPE = torch.float64

STOP_EPOCHS = "max_epochs"
STOP_MIN_GRAD = "min_grad"
STOP_MU_MAX = "max_mu"

ProgressCallback = Callable[[int, Any, Any, Any], None]


# --------------------------------------------------------------------------------------
# Parameter layout and initialisation
# --------------------------------------------------------------------------------------


def nguyen_widrow_init(
    n_features: int, hidden_units: int, random_state: int | np.random.RandomState | None = None
) -> np.ndarray:
    """Draw one flat initial parameter vector like MATLAB ``initnw``.

    The hidden (``tansig``) layer uses Nguyen-Widrow: weight rows are random directions of
    magnitude ``0.7 h^(1/d)`` and biases are spread evenly over ``[-mag, mag]``, both scaled by
    2 to map the tanh active region ``[-2, 2]``; inputs are already mapped to ``[-1, 1]`` by
    mapminmax. The ``purelin`` output layer has an infinite active region, for which initnw
    falls back to ``rands`` (uniform on ``[-1, 1]``), and so do we.

    Parameters
    ----------
    n_features : int
        Number of inputs ``d``.
    hidden_units : int
        Number of hidden units ``h`` (0 gives a linear model, initialised with ``rands``).
    random_state : int, RandomState or None
        Source of randomness.

    Returns
    -------
    numpy.ndarray of shape (n_parameters,)
        Layout ``[W1 (h*d, row-major), b1 (h), W2 (h), b2 (1)]``, or ``[w (d), b]`` if
        ``h == 0``.
    """
    rng = check_random_state(random_state)
    d, h = n_features, hidden_units
    if h == 0:
        return rng.uniform(-1.0, 1.0, size=d + 1)
    magnitude = 0.7 * h ** (1.0 / d)
    # randnr: uniform random rows normalised to unit length.
    direction = rng.uniform(-1.0, 1.0, size=(h, d))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    w1 = magnitude * direction
    b1 = np.zeros(h) if h == 1 else magnitude * np.linspace(-1.0, 1.0, h) * np.sign(w1[:, 0])
    # tansig('active') is [-2, 2]: net inputs designed for [-1, 1] are stretched by 2.
    w1 *= 2.0
    b1 *= 2.0
    w2 = rng.uniform(-1.0, 1.0, size=h)
    b2 = rng.uniform(-1.0, 1.0, size=1)
    return np.concatenate([w1.ravel(), b1, w2, b2])


def _unpack(theta: torch.Tensor, d: int, h: int) -> tuple[torch.Tensor, ...]:
    """Split a batch of flat parameter vectors (B, P) into W1, b1, W2, b2."""
    batch = theta.shape[0]
    if h == 0:
        return theta[:, :0], theta[:, :0], theta[:, :d], theta[:, d]
    w1 = theta[:, : h * d].reshape(batch, h, d)
    b1 = theta[:, h * d : h * d + h]
    w2 = theta[:, h * d + h : h * d + 2 * h]
    return w1, b1, w2, theta[:, -1]


def _tanh_(pre: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """``tanh(pre)`` as ``2 sigmoid(2 pre) - 1``, overwriting ``pre`` (or into ``out``).

    torch's float64 ``sigmoid`` is vectorised and its ``tanh`` is not: this is about 3x
    faster, and within 4e-16 of ``tanh`` everywhere (an absolute error; the network only
    ever sums these values).
    """
    if pre.requires_grad:  # autograd (tests): no in-place arithmetic
        return torch.tanh(pre) if out is None else out.copy_(torch.tanh(pre))
    out = pre if out is None else out
    torch.sigmoid(pre.mul_(2.0), out=out)
    return out.mul_(2.0).sub_(1.0)


def _forward(theta: torch.Tensor, x: torch.Tensor, h: int) -> torch.Tensor:
    """Network outputs (B, N) for a batch of parameter vectors (B, P) and inputs (N, d)."""
    d = x.shape[1]
    w1, b1, w2, b2 = _unpack(theta, d, h)
    if h == 0:
        return torch.einsum("nd,bd->bn", x, w2) + b2[:, None]
    batch, n = theta.shape[0], x.shape[0]
    act = _tanh_(torch.baddbmm(b1[:, None, :], x.expand(batch, n, d), w1.transpose(1, 2)))
    return torch.bmm(act, w2[:, :, None])[:, :, 0] + b2[:, None]


def _forward_jacobian(
    theta: torch.Tensor, x: torch.Tensor, h: int, out: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Outputs (B, N) and analytic Jacobian d output / d theta (B, N, P).

    With residuals ``e = output - target`` this is also the Jacobian of the residuals.
    ``out`` is an optional preallocated (B, N, P) buffer that is overwritten: for large N a
    fresh allocation every epoch costs more (page faults) than filling the Jacobian itself.
    """
    n, d = x.shape
    batch, p = theta.shape
    jac = torch.empty(batch, n, p, dtype=theta.dtype) if out is None else out
    jac[:, :, -1] = 1.0
    if h == 0:
        jac[:, :, :d] = x
        return _forward(theta, x, h), jac
    w1, b1, w2, b2 = _unpack(theta, d, h)
    # Column blocks of J, written in place: [d/dW1 (h*d) | d/db1 (h) | d/dW2 (h) | d/db2].
    act = jac[:, :, h * d + h : h * d + 2 * h]
    _tanh_(torch.baddbmm(b1[:, None, :], x.expand(batch, n, d), w1.transpose(1, 2)), out=act)
    # d out / d b1_j = W2_j (1 - a_j^2); d out / d W1_jk = that times x_k.
    delta = jac[:, :, h * d : h * d + h]
    torch.mul(act, act, out=delta)
    delta.neg_().add_(1.0).mul_(w2[:, None, :])
    torch.mul(delta[..., None], x[None, :, None, :], out=jac[:, :, : h * d].view(batch, n, h, d))
    out_val = torch.bmm(act, w2[:, :, None])[:, :, 0] + b2[:, None]
    return out_val, jac


#: Rows per block of the blocked normal equations: a block of ``[J | e]`` (P + 1 rows of this
#: many float64) stays in the core's cache between being written and being multiplied.
_BLOCK_ROWS = 2048


class _TanhWorkspace:
    """Trial forwards and normal equations of tanh networks (h > 0), one batch element at a time.

    A trial forward stores its ``s = sigmoid(2u)`` (``tanh u = 2 s - 1``, folded into the
    weights: torch's float64 ``sigmoid`` is vectorised and its ``tanh`` is not) and its
    residuals in the element's trial slot; accepting the step swaps slots, so the Jacobian at
    the accepted weights needs neither a new forward pass nor the full (N, P) Jacobian.
    :meth:`gram` writes ``[J | e]'`` block by block of rows into one small feature-major buffer
    (every write a contiguous run) and accumulates one symmetric rank-k update per block
    (numpy's ``A @ A.T`` on views of one buffer is BLAS ``syrk``), which gives ``J'J`` and
    ``J'e`` in one product. Equal to ``J'J`` and ``J'e`` of :func:`_forward_jacobian` to
    rounding.

    Buffer rows: W1 input-major (row ``k h + i`` is ``g_i x_k``), then b1 (``g_i``), W2
    (``a_i``), b2 (ones) and the residual, with ``g = s - s^2``: the true ``d out / d b1_i`` is
    ``4 w2_i g_i``, a column scale applied to the small result instead of to every row. The
    P x P results are permuted back to the flat layout ``[W1 | b1 | W2 | b2]``.
    """

    def __init__(
        self, x: np.ndarray, targets: np.ndarray, h: int, block_rows: int = _BLOCK_ROWS
    ) -> None:
        n, d = x.shape
        batch = targets.shape[0]
        p = n_parameters(d, h)
        self.n, self.d, self.h, self.p = n, d, h, p
        # Inputs feature-major with a row of ones, so one product gives W1 x + b1.
        self.z = np.empty((d + 1, n))
        self.z[:d] = x.T
        self.z[d] = 1.0
        self.targets = np.ascontiguousarray(targets)
        # Slot self.slot[b] holds element b's accepted weights; the other one its trial.
        self.s = np.empty((2, batch, h, n))
        self.s_torch = torch.from_numpy(self.s)
        self.resid = np.empty((2, batch, n))
        self.slot = np.zeros(batch, dtype=np.intp)
        # Equal blocks (the last one at most as long as the others).
        n_blocks = -(-n // block_rows)
        self.block = -(-n // n_blocks)
        self.jac = np.empty((p + 1, self.block))
        self.jac[p - 1] = 1.0  # d out / d b2, written once
        self.jac_torch = torch.from_numpy(self.jac)
        # The W1 rows as (d, h, block): one broadcast product writes them all.
        self.w1_rows = self.jac_torch[: d * h].view(d, h, self.block)
        self.z_torch = torch.from_numpy(self.z)
        self.minus_one = torch.tensor(-1.0, dtype=_DTYPE)
        self.gram_sum = np.empty((p + 1, p + 1))
        self.gram_block = np.empty((p + 1, p + 1))
        pos = np.arange(p)
        pos[: h * d] = (np.arange(h * d) % d) * h + np.arange(h * d) // d
        self.pos = pos

    def trial(self, b: int, theta: np.ndarray) -> float:
        """Forward pass of element ``b`` at ``theta`` (P,) into its trial slot; return ``E_D``."""
        d, h = self.d, self.h
        slot = 1 - self.slot[b]
        w1, b1 = theta[: h * d].reshape(h, d), theta[h * d : h * d + h]
        w2, b2 = theta[h * d + h : h * d + 2 * h], theta[-1]
        w1b = np.empty((h, d + 1))
        w1b[:, :d] = 2.0 * w1
        w1b[:, d] = 2.0 * b1
        s = self.s[slot, b]
        np.matmul(w1b, self.z, out=s)
        s_torch = self.s_torch[slot, b]
        torch.sigmoid(s_torch, out=s_torch)
        e = self.resid[slot, b]
        np.matmul(2.0 * w2, s, out=e)
        e += b2 - w2.sum()
        e -= self.targets[b]
        return float(e @ e)

    def accept(self, b: int) -> None:
        """Make element ``b``'s last trial its accepted state."""
        self.slot[b] = 1 - self.slot[b]

    def gram(self, b: int, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``J'J`` (P, P) and ``J'e`` (P,) of element ``b`` at its accepted ``theta``."""
        d, h, p, n = self.d, self.h, self.p, self.n
        s, e = self.s_torch[self.slot[b], b], self.resid[self.slot[b], b]
        jac, minus_one = self.jac_torch, self.minus_one
        for r0 in range(0, n, self.block):
            r1 = min(r0 + self.block, n)
            blk = jac[:, : r1 - r0]
            s_blk = s[:, r0:r1]
            # One pass each: a = 2 s - 1, and g = s - s^2, which is d out / d b1 = 4 w2 g
            # without its column scale 4 w2 (applied to the P x P result below).
            torch.add(minus_one, s_blk, alpha=2.0, out=blk[(d + 1) * h : (d + 2) * h])
            g = blk[d * h : (d + 1) * h]
            torch.addcmul(s_blk, s_blk, s_blk, value=-1.0, out=g)
            torch.mul(g, self.z_torch[:d, None, r0:r1], out=self.w1_rows[:, :, : r1 - r0])
            self.jac[p, : r1 - r0] = e[r0:r1]
            if r0 == 0:
                np.matmul(self.jac[:, : r1 - r0], self.jac[:, : r1 - r0].T, out=self.gram_sum)
            else:
                np.matmul(self.jac[:, : r1 - r0], self.jac[:, : r1 - r0].T, out=self.gram_block)
                self.gram_sum += self.gram_block
        scale = np.ones(p + 1)
        scale[: (d + 1) * h] = np.tile(4.0 * theta[h * d + h : h * d + 2 * h], d + 1)
        pos = self.pos
        gram = self.gram_sum[np.ix_(pos, pos)] * np.outer(scale[pos], scale[pos])
        jte = self.gram_sum[pos, p] * scale[pos]
        return gram, jte


# --------------------------------------------------------------------------------------
# Batched Levenberg-Marquardt with Bayesian regularisation
# --------------------------------------------------------------------------------------


class _LinearWorkspace:
    """The :class:`_TanhWorkspace` interface for the linear model (h = 0): ``J = [x | 1]``."""

    def __init__(self, x: np.ndarray, targets: np.ndarray) -> None:
        n, d = x.shape
        self.jac = np.empty((n, d + 1))
        self.jac[:, :d] = x
        self.jac[:, d] = 1.0
        self.jtj = self.jac.T @ self.jac  # the Jacobian does not depend on the weights
        self.targets = np.ascontiguousarray(targets)
        self.resid = np.empty((2, targets.shape[0], n))
        self.slot = np.zeros(targets.shape[0], dtype=np.intp)

    def trial(self, b: int, theta: np.ndarray) -> float:
        e = self.resid[1 - self.slot[b], b]
        np.matmul(self.jac, theta, out=e)
        e -= self.targets[b]
        return float(e @ e)

    def accept(self, b: int) -> None:
        self.slot[b] = 1 - self.slot[b]

    def gram(self, b: int, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.jtj.copy(), self.resid[self.slot[b], b] @ self.jac


def _log_evidence(
    ed: np.ndarray,
    ew: np.ndarray,
    alpha: np.ndarray,
    beta: np.ndarray,
    logdet_a: np.ndarray,
    n: int,
    p: int,
    h: int,
) -> np.ndarray:
    """MacKay log evidence for F = beta E_D + alpha E_W (see module docstring)."""
    symmetry = math.lgamma(h + 1) + h * math.log(2.0)
    # A diverged element can have alpha <= 0: its evidence is NaN and it never wins.
    with np.errstate(invalid="ignore", divide="ignore"):
        return (
            -beta * ed
            - alpha * ew
            - 0.5 * logdet_a
            + 0.5 * p * np.log(alpha)
            + 0.5 * n * np.log(beta)
            - 0.5 * n * math.log(math.pi)
            + symmetry
        )


def _posterior(jtj: np.ndarray, alpha: float, beta: float) -> tuple[np.ndarray, float]:
    """Return ``A^-1`` and ``log det A`` for ``A = beta J'J + alpha I`` (one element)."""
    a_mat = beta * jtj
    a_mat.flat[:: a_mat.shape[0] + 1] += alpha
    try:
        chol = np.linalg.cholesky(a_mat)
    except np.linalg.LinAlgError:
        # alpha > 0 makes A positive definite in exact arithmetic; fall back to a general
        # inverse and slogdet if rounding broke the Cholesky factorisation.
        return np.linalg.pinv(a_mat, hermitian=True), float(np.linalg.slogdet(a_mat)[1])
    # A^-1 = L^-T L^-1, symmetric by construction (numpy forms X.T @ X as a syrk).
    chol_inv = np.linalg.inv(chol)
    logdet = 2.0 * float(np.log(np.diagonal(chol)).sum())
    return chol_inv.T @ chol_inv, logdet


def train_br_batch(
    x: np.ndarray | torch.Tensor,
    targets: np.ndarray | torch.Tensor,
    theta0: np.ndarray | torch.Tensor,
    hidden_units: int,
    *,
    epochs: int = EPOCHS,
    mu: float = MU,
    mu_dec: float = MU_DEC,
    mu_inc: float = MU_INC,
    mu_max: float = MU_MAX,
    min_grad: float = MIN_GRAD,
    on_epoch: Callable[[int, dict[str, np.ndarray]], None] | None = None,
) -> dict[str, Any]:
    """Train a batch of independent networks with trainbr's LM + evidence updates.

    Every batch element ``b`` is its own problem: parameters ``theta0[b]``, targets
    ``targets[b]`` (already scaled), and its own mu, alpha, beta, acceptance and stop state.
    All elements share the (scaled) inputs ``x`` and the workspace buffers; each epoch steps
    every active element in turn. Running a batch of size ``B`` gives the same results as
    ``B`` runs of size 1.

    Parameters
    ----------
    x : array of shape (N, d)
        Scaled inputs.
    targets : array of shape (B, N)
        Scaled targets, one row per batch element.
    theta0 : array of shape (B, P)
        Initial flat parameter vectors (see :func:`nguyen_widrow_init`).
    hidden_units : int
        Number of hidden units ``h`` (0 for the linear model).
    epochs, mu, mu_dec, mu_inc, mu_max, min_grad
        trainbr training parameters.
    on_epoch : callable, optional
        Called as ``on_epoch(epoch, state)`` at every epoch with numpy arrays of shape
        ``(B,)`` under keys ``F``, ``gamma``, ``mu``, ``log_evidence``. Used for progress
        reporting; computing ``log_evidence`` costs one extra Cholesky per element and epoch.

    Returns
    -------
    dict
        numpy arrays: ``theta`` (B, P), ``alpha``, ``beta``, ``gamma``, ``F``, ``E_D``,
        ``E_W``, ``mu``, ``log_evidence``, ``n_iter`` (B,), ``n_trials`` (B,) (forward passes
        of the LM inner loop), ``covariance`` (B, P, P) (the parameter posterior covariance
        ``(2A)^-1``) and list ``stop_reason``.
    """
    # The products go through numpy's BLAS: hold it to torch's thread count. Left at its
    # default it spins a thread per core in every worker process of a parallel train, and the
    # workers then fight over the cores.
    with threadpool_limits(limits=torch.get_num_threads(), user_api="blas"):
        return _train_br_batch(
            _float64(x), _float64(targets), _float64(theta0).copy(), hidden_units,
            epochs=epochs, mu=mu, mu_dec=mu_dec, mu_inc=mu_inc, mu_max=mu_max,
            min_grad=min_grad, on_epoch=on_epoch,
        )  # fmt: skip


def _float64(a: np.ndarray | torch.Tensor) -> np.ndarray:
    """A C-contiguous float64 numpy array of ``a`` (no copy when it already is one)."""
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    return np.ascontiguousarray(a, dtype=np.float64)


def _train_br_batch(
    x: np.ndarray,
    targets: np.ndarray,
    theta: np.ndarray,
    hidden_units: int,
    *,
    epochs: int,
    mu: float,
    mu_dec: float,
    mu_inc: float,
    mu_max: float,
    min_grad: float,
    on_epoch: Callable[[int, dict[str, np.ndarray]], None] | None,
) -> dict[str, Any]:
    """:func:`train_br_batch` inside its BLAS thread limit; ``theta`` is updated in place."""
    batch, p = theta.shape
    n = x.shape[0]
    h = hidden_units
    work = _TanhWorkspace(x, targets, h) if h > 0 else _LinearWorkspace(x, targets)
    jtj = np.empty((batch, p, p))
    jte = np.empty((batch, p))
    ed = np.empty(batch)
    for b in range(batch):
        ed[b] = work.trial(b, theta[b])
        work.accept(b)
        jtj[b], jte[b] = work.gram(b, theta[b])
    ew = np.einsum("bp,bp->b", theta, theta)

    # trainbr initialisation (not alpha=0, beta=1; see module docstring).
    gamma = np.full(batch, float(p))
    beta = np.ones(batch)
    alpha = np.ones(batch)
    for b in range(batch):
        if ed[b] != 0 and (n - p) / (2.0 * ed[b]) > 0:
            beta[b] = (n - p) / (2.0 * ed[b])
        if ew[b] != 0:
            alpha[b] = p / (2.0 * ew[b])
    f_val = beta * ed + alpha * ew
    mu_b = np.full(batch, float(mu))

    active = np.ones(batch, dtype=bool)
    stop_reason: list[str] = [""] * batch
    n_iter = np.zeros(batch, dtype=np.int64)
    n_trials = np.zeros(batch, dtype=np.int64)

    for epoch in range(epochs + 1):
        # --- stopping criteria, in trainbr's order ---------------------------------------
        for b in np.flatnonzero(active):
            if epoch == epochs:
                stop_reason[b] = STOP_EPOCHS
            elif 2.0 * math.sqrt(float(jte[b] @ jte[b])) <= min_grad:
                stop_reason[b] = STOP_MIN_GRAD
            elif mu_b[b] > mu_max:
                stop_reason[b] = STOP_MU_MAX
            if stop_reason[b]:
                active[b] = False
                n_iter[b] = epoch

        if on_epoch is not None:
            logdet = np.array([_posterior(jtj[b], alpha[b], beta[b])[1] for b in range(batch)])
            state = {
                "F": f_val.copy(),
                "gamma": gamma.copy(),
                "mu": mu_b.copy(),
                "log_evidence": _log_evidence(ed, ew, alpha, beta, logdet, n, p, h),
            }
            on_epoch(epoch, state)

        if not active.any():
            break

        for b in np.flatnonzero(active):
            # --- Levenberg-Marquardt: raise mu until F decreases -------------------------
            rhs = -(beta[b] * jte[b] + alpha[b] * theta[b])
            beta_jtj = beta[b] * jtj[b]
            accepted = False
            while True:
                a_mat = beta_jtj.copy()
                a_mat.flat[:: p + 1] += mu_b[b] + alpha[b]
                try:
                    dx = np.linalg.solve(a_mat, rhs)
                except np.linalg.LinAlgError:
                    dx = None
                if dx is not None and np.isfinite(dx).all():
                    theta2 = theta[b] + dx
                    ed2 = work.trial(b, theta2)
                    n_trials[b] += 1
                    ew2 = float(theta2 @ theta2)
                    f2 = beta[b] * ed2 + alpha[b] * ew2
                    if math.isfinite(f2) and f2 < f_val[b]:
                        theta[b], ed[b], ew[b], f_val[b] = theta2, ed2, ew2, f2
                        mu_b[b] = max(mu_b[b] * mu_dec, _MU_FLOOR)
                        work.accept(b)
                        accepted = True
                        break
                mu_b[b] *= mu_inc
                if mu_b[b] > mu_max:
                    break
            if not accepted:
                continue

            # --- new Jacobian, then the evidence update (old alpha and beta) --------------
            jtj[b], jte[b] = work.gram(b, theta[b])
            a_inv = _posterior(jtj[b], alpha[b], beta[b])[0]
            gamma[b] = p - alpha[b] * float(np.trace(a_inv))
            alpha[b] = 1.0 if ew[b] == 0 else gamma[b] / (2.0 * ew[b])
            beta[b] = 1.0 if ed[b] == 0 else (n - gamma[b]) / (2.0 * ed[b])
            f_val[b] = beta[b] * ed[b] + alpha[b] * ew[b]

    covariance = np.empty((batch, p, p))
    logdet = np.empty(batch)
    for b in range(batch):
        a_inv, logdet[b] = _posterior(jtj[b], alpha[b], beta[b])
        covariance[b] = 0.5 * a_inv
    return {
        "theta": theta,
        "alpha": alpha,
        "beta": beta,
        "gamma": gamma,
        "F": f_val,
        "E_D": ed,
        "E_W": ew,
        "mu": mu_b,
        "log_evidence": _log_evidence(ed, ew, alpha, beta, logdet, n, p, h),
        "n_iter": n_iter,
        "n_trials": n_trials,
        "stop_reason": stop_reason,
        "covariance": covariance,
    }


@contextlib.contextmanager
def _torch_threads(n_threads: int | None) -> Iterator[None]:
    """Temporarily set torch's intra-op thread count (None: leave it alone).

    torch's setting is process-global, so it is restored on exit rather than set at import.
    """
    if n_threads is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(n_threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


# --------------------------------------------------------------------------------------
# The estimator
# --------------------------------------------------------------------------------------


def _first_nonfinite(arr: np.ndarray, name: str) -> None:
    """Raise ValueError naming the first (row, column) of ``arr`` that is NaN or inf."""
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad.reshape(arr.shape[0], -1))[0])
        value = arr.reshape(arr.shape[0], -1)[row, col]
        raise ValueError(
            f"{name} contains NaN or inf: first non-finite value {value!r} at row {row}, "
            f"column {col}"
        )


class BayesianRegularizedMLP(RegressorMixin, BaseEstimator):
    """One-hidden-layer tanh MLP trained like MATLAB ``trainbr`` (Bayesian regularisation).

    Inputs and targets are scaled to [-1, 1] (mapminmax), weights start from Nguyen-Widrow,
    and Levenberg-Marquardt minimises ``F = beta E_D + alpha E_W`` while alpha and beta are
    re-estimated from the evidence after every accepted step. ``n_restarts`` random
    initialisations are trained in one call and the one with the highest log evidence is
    kept. Multi-output targets get one independent network per column (all trained in the
    same call). See the module docstring for formulae and MATLAB details.

    Parameters
    ----------
    hidden_units : int, default=15
        Number of tanh hidden units. 0 gives Bayesian linear regression ``y = w'x + b`` on
        the scaled data (the bias is regularised like the weights).
    n_restarts : int, default=4
        Number of random initialisations per output, trained together.
    epochs : int, default=1000
        Maximum number of LM epochs (trainbr ``epochs``).
    mu : float, default=0.005
        Initial Marquardt parameter.
    mu_dec : float, default=0.1
        Factor applied to mu after an accepted step.
    mu_inc : float, default=10
        Factor applied to mu after a rejected step.
    mu_max : float, default=1e10
        Training of a restart stops when mu exceeds this.
    min_grad : float, default=1e-7
        Training of a restart stops when ``||grad E_D||`` falls to this.
    random_state : int, RandomState or None, default=None
        Seed for the Nguyen-Widrow initial weights.
    verbose : bool, default=False
        Log epoch, F, gamma and mu of the currently best restart (by log evidence) at INFO
        level on the ``pipeline.train.brnn`` logger every epoch.
    callback : callable or None, default=None
        ``callback(epoch, F, gamma, mu)`` called every epoch with the values of the
        currently best restart: floats for 1-D ``y``, arrays of shape (n_outputs,) for 2-D.
    n_threads : int or None, default=None
        If set, torch's intra-op thread count during ``fit`` and ``predict`` (restored
        afterwards; torch's setting is process-global, so do not fit concurrently from
        several Python threads with different values). Small networks gain nothing from more
        threads (``benchmarks/bench_brnn.py``). None leaves torch as it is.

    Attributes
    ----------
    alpha_, beta_, gamma_ : float or ndarray of shape (n_outputs,)
        Weight-decay and noise hyperparameters and effective number of parameters of the
        winning restart; noise variance in scaled units is ``1 / (2 beta_)``.
    W1_ : ndarray of shape (h, d) or (n_outputs, h, d)
        Hidden weights (scaled-input space). Empty ``(0, d)`` if ``hidden_units == 0``.
    b1_ : ndarray of shape (h,) or (n_outputs, h)
        Hidden biases.
    W2_ : ndarray of shape (h,) or (n_outputs, h)
        Output weights; for ``hidden_units == 0`` the linear weights, shape (d,).
    b2_ : float or ndarray of shape (n_outputs,)
        Output bias.
    covariance_ : ndarray of shape (P, P) or (n_outputs, P, P)
        Parameter posterior covariance ``(2 (beta J'J + alpha I))^-1`` at the solution.
    x_min_, x_max_ : ndarray of shape (d,)
        Input scaling ranges.
    y_min_, y_max_ : float or ndarray of shape (n_outputs,)
        Target scaling ranges.
    n_iter_ : int or ndarray of shape (n_outputs,)
        Epochs run by the winning restart.
    log_evidence_ : float or ndarray of shape (n_outputs,)
        Log evidence of the winning restart (scaled space).
    stop_reason_ : str or list of str
        Why the winning restart stopped: ``"max_epochs"``, ``"min_grad"`` or ``"max_mu"``.
    restarts_ : list of dict, or list (per output) of list of dict
        Every restart's final ``F``, ``gamma``, ``alpha``, ``beta``, ``log_evidence``,
        ``epochs``, ``stop_reason`` and ``selected``.
    best_restart_ : int or ndarray of shape (n_outputs,)
        Index of the winning restart.
    n_parameters_ : int
        Number of weights and biases of one network.
    n_features_in_ : int
        Number of input features.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> X = rng.uniform(-1, 1, size=(200, 2))
    >>> y = np.sin(2 * X[:, 0]) + X[:, 1] ** 2 + 0.05 * rng.normal(size=200)
    >>> model = BayesianRegularizedMLP(hidden_units=5, epochs=100, random_state=0, n_threads=1)
    >>> model = model.fit(X, y)
    >>> mean, std = model.predict(X[:3], return_std=True)
    """

    def __init__(
        self,
        hidden_units: int = 15,
        n_restarts: int = 4,
        epochs: int = EPOCHS,
        mu: float = MU,
        mu_dec: float = MU_DEC,
        mu_inc: float = MU_INC,
        mu_max: float = MU_MAX,
        min_grad: float = MIN_GRAD,
        random_state: int | np.random.RandomState | None = None,
        verbose: bool = False,
        callback: ProgressCallback | None = None,
        n_threads: int | None = None,
    ) -> None:
        self.hidden_units = hidden_units
        self.n_restarts = n_restarts
        self.epochs = epochs
        self.mu = mu
        self.mu_dec = mu_dec
        self.mu_inc = mu_inc
        self.mu_max = mu_max
        self.min_grad = min_grad
        self.random_state = random_state
        self.verbose = verbose
        self.callback = callback
        self.n_threads = n_threads

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        return tags

    # ---------------------------------------------------------------- validation helpers
    def _check_hyperparameters(self) -> None:
        def _int(name: str, low: int) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")

        _int("hidden_units", 0)
        _int("n_restarts", 1)
        _int("epochs", 0)
        if not self.mu > 0:
            raise ValueError(f"mu must be > 0, got {self.mu!r}")
        if not 0 < self.mu_dec < 1:
            raise ValueError(f"mu_dec must be in (0, 1), got {self.mu_dec!r}")
        if not self.mu_inc > 1:
            raise ValueError(f"mu_inc must be > 1, got {self.mu_inc!r}")
        if not self.mu_max >= self.mu:
            raise ValueError(f"mu_max must be >= mu, got {self.mu_max!r}")
        if not self.min_grad >= 0:
            raise ValueError(f"min_grad must be >= 0, got {self.min_grad!r}")
        if self.n_threads is not None:
            _int("n_threads", 1)
        if self.callback is not None and not callable(self.callback):
            raise ValueError("callback must be callable or None")

    # ------------------------------------------------------------------------------ fit
    def fit(self, X: Any, y: Any) -> BayesianRegularizedMLP:
        """Train the network(s) with Bayesian regularisation.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Inputs. Must be finite and no column may be constant.
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
            Targets. A 2-D ``y`` trains one independent network per column.

        Returns
        -------
        self : BayesianRegularizedMLP
            The fitted estimator.

        Raises
        ------
        ValueError
            On NaN/inf (naming the first row and column), constant input or target columns,
            fewer rows than network parameters, or mismatched lengths.
        """
        self._check_hyperparameters()
        # Validate X and y separately: the joint X/y path of validate_data always rejects a
        # non-finite y with a message that does not say where; we report row and column.
        X, y = validate_data(
            self,
            X,
            y,
            validate_separately=(
                {"dtype": np.float64, "ensure_all_finite": False},
                {"dtype": np.float64, "ensure_all_finite": False, "ensure_2d": False},
            ),
        )
        check_consistent_length(X, y)
        _first_nonfinite(X, "X")
        _first_nonfinite(y, "y")
        multi = y.ndim == 2
        y2 = y.reshape(len(y), -1)
        n, d = X.shape
        k = y2.shape[1]
        h = int(self.hidden_units)
        p = n_parameters(d, h)
        if n < p:
            raise ValueError(
                f"X has {n} rows (n_samples={n}) but a network with {d} inputs and {h} hidden "
                f"units has {p} parameters; trainbr needs at least as many rows as parameters "
                f"({n} < {p}). Use fewer hidden_units or more data."
            )

        # mapminmax divides by (max - min); MATLAB silently passes constant rows through,
        # but a constant column carries no information and signals a data bug here.
        x_min, x_max = X.min(axis=0), X.max(axis=0)
        for j in np.flatnonzero(x_max == x_min):
            raise ValueError(
                f"input column {j} of X is constant (all values {x_min[j]!r}); mapminmax "
                "scaling to [-1, 1] would divide by zero. Remove the column."
            )
        y_min, y_max = y2.min(axis=0), y2.max(axis=0)
        for j in np.flatnonzero(y_max == y_min):
            raise ValueError(
                f"target column {j} of y is constant (all values {y_min[j]!r}); mapminmax "
                "scaling to [-1, 1] would divide by zero."
            )
        xs = 2.0 * (X - x_min) / (x_max - x_min) - 1.0
        ys = 2.0 * (y2 - y_min) / (y_max - y_min) - 1.0

        # Batch layout: element (output o, restart r) is at index o * R + r.
        r_count = int(self.n_restarts)
        rng = check_random_state(self.random_state)
        theta0 = np.stack([nguyen_widrow_init(d, h, rng) for _ in range(k * r_count)])
        targets = np.repeat(ys.T, r_count, axis=0)

        on_epoch = None
        if self.verbose or self.callback is not None:
            on_epoch = self._make_progress(k, r_count, multi)
        with _torch_threads(self.n_threads):
            result = train_br_batch(
                xs,
                targets,
                theta0,
                h,
                epochs=int(self.epochs),
                mu=self.mu,
                mu_dec=self.mu_dec,
                mu_inc=self.mu_inc,
                mu_max=self.mu_max,
                min_grad=self.min_grad,
                on_epoch=on_epoch,
            )
        self._store(result, d, h, k, r_count, multi)
        self.x_min_, self.x_max_ = x_min, x_max
        self.y_min_ = y_min if multi else float(y_min[0])
        self.y_max_ = y_max if multi else float(y_max[0])
        self.n_parameters_ = p
        return self

    def _make_progress(
        self, k: int, r_count: int, multi: bool
    ) -> Callable[[int, dict[str, np.ndarray]], None]:
        """Reduce per-element training state to the best restart of each output."""

        def on_epoch(epoch: int, state: dict[str, np.ndarray]) -> None:
            best = state["log_evidence"].reshape(k, r_count).argmax(axis=1)
            idx = np.arange(k) * r_count + best
            f_val, gamma, mu = state["F"][idx], state["gamma"][idx], state["mu"][idx]
            if self.verbose:
                _LOG.info(
                    "epoch %d: F=%s gamma=%s mu=%s",
                    epoch,
                    np.array2string(f_val, precision=6),
                    np.array2string(gamma, precision=3),
                    np.array2string(mu, precision=1),
                )
            if self.callback is not None:
                if multi:
                    self.callback(epoch, f_val, gamma, mu)
                else:
                    self.callback(epoch, float(f_val[0]), float(gamma[0]), float(mu[0]))

        return on_epoch

    def _store(
        self, result: dict[str, Any], d: int, h: int, k: int, r_count: int, multi: bool
    ) -> None:
        """Pick the best restart per output and set the learned attributes."""
        log_ev = result["log_evidence"].reshape(k, r_count)
        # A diverged restart could give NaN evidence; never let it win.
        best = np.nanargmax(np.where(np.isfinite(log_ev), log_ev, -np.inf), axis=1)
        idx = np.arange(k) * r_count + best
        theta = result["theta"][idx]
        tt = torch.as_tensor(theta)
        w1, b1, w2, b2 = (t.numpy().copy() for t in _unpack(tt, d, h))
        if h == 0:
            w1, b1 = np.zeros((k, 0, d)), np.zeros((k, 0))

        restarts = []
        for o in range(k):
            records = []
            for r in range(r_count):
                i = o * r_count + r
                records.append(
                    {
                        "F": float(result["F"][i]),
                        "gamma": float(result["gamma"][i]),
                        "alpha": float(result["alpha"][i]),
                        "beta": float(result["beta"][i]),
                        "log_evidence": float(result["log_evidence"][i]),
                        "epochs": int(result["n_iter"][i]),
                        "stop_reason": result["stop_reason"][i],
                        "selected": bool(r == best[o]),
                    }
                )
            restarts.append(records)

        def pick(values: np.ndarray) -> Any:
            return values if multi else values[0]

        self.W1_, self.b1_, self.W2_ = pick(w1), pick(b1), pick(w2)
        self.b2_ = pick(b2) if multi else float(b2[0])
        self.covariance_ = pick(result["covariance"][idx])
        scalars = {
            "alpha_": result["alpha"][idx],
            "beta_": result["beta"][idx],
            "gamma_": result["gamma"][idx],
            "log_evidence_": result["log_evidence"][idx],
        }
        for name, values in scalars.items():
            setattr(self, name, values if multi else float(values[0]))
        self.n_iter_ = result["n_iter"][idx] if multi else int(result["n_iter"][idx[0]])
        reasons = [result["stop_reason"][i] for i in idx]
        self.stop_reason_ = reasons if multi else reasons[0]
        self.best_restart_ = best if multi else int(best[0])
        self.restarts_ = restarts if multi else restarts[0]

    # -------------------------------------------------------------------------- predict
    def _stacked(self, name: str) -> np.ndarray:
        """Learned attribute with a leading n_outputs axis (also for 1-D y)."""
        value = np.asarray(getattr(self, name), dtype=np.float64)
        return value if isinstance(self.restarts_[0], list) else value[None, ...]

    def to_params(self) -> dict[str, Any]:
        """Return numpy arrays that fully determine prediction (mean and std).

        Returns
        -------
        dict
            ``hidden_units``, ``multi_output``, ``W1`` (k, h, d), ``b1`` (k, h), ``W2``
            (k, h or d), ``b2`` (k,), ``beta`` (k,), ``covariance`` (k, P, P), ``x_min``,
            ``x_max`` (d,), ``y_min``, ``y_max`` (k,); every array is a float64 copy. Feed
            it to :func:`mlp_predict_numpy`.
        """
        check_is_fitted(self)
        params: dict[str, Any] = {
            "hidden_units": int(self.hidden_units),
            "multi_output": isinstance(self.restarts_[0], list),
        }
        for key in ("W1", "b1", "W2", "b2", "beta", "covariance", "y_min", "y_max"):
            params[key] = self._stacked(f"{key}_").copy()
        params["x_min"] = np.array(self.x_min_, dtype=np.float64)
        params["x_max"] = np.array(self.x_max_, dtype=np.float64)
        return params

    def predict(
        self, X: Any, return_std: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Predict the posterior mean, and optionally the predictive standard deviation.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Inputs.
        return_std : bool, default=False
            If True also return the predictive standard deviation (noise plus weight
            uncertainty, MacKay's Gauss-Newton approximation), in target units.

        Returns
        -------
        y_mean : ndarray of shape (n_samples,) or (n_samples, n_outputs)
        y_std : ndarray of the same shape, only if ``return_std``
        """
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64, ensure_all_finite=False)
        _first_nonfinite(X, "X")
        h = int(self.hidden_units)
        xs = torch.as_tensor(2.0 * (X - self.x_min_) / (self.x_max_ - self.x_min_) - 1.0)
        w1, b1, w2 = self._stacked("W1_"), self._stacked("b1_"), self._stacked("W2_")
        b2 = self._stacked("b2_")
        k = b2.shape[0]
        theta = np.concatenate([w1.reshape(k, -1), b1, w2, b2[:, None]], axis=1)
        with _torch_threads(self.n_threads):
            theta_t = torch.as_tensor(theta)
            if not return_std:
                # The mean alone needs no Jacobian (same arithmetic as _forward_jacobian).
                out = _forward(theta_t, xs, h)
            else:
                out, jac = _forward_jacobian(theta_t, xs, h)
                cov = torch.as_tensor(self._stacked("covariance_"))
                weight_var = torch.einsum("bnp,bpq,bnq->bn", jac, cov, jac).numpy().T
        half_range = 0.5 * (self._stacked("y_max_") - self._stacked("y_min_"))
        mean = (out.numpy().T + 1.0) * half_range + self._stacked("y_min_")
        std = None
        if return_std:
            std = np.sqrt(0.5 / self._stacked("beta_") + weight_var) * half_range
        if not isinstance(self.restarts_[0], list):
            mean = mean[:, 0]
            std = std[:, 0] if std is not None else None
        return (mean, std) if return_std else mean
