"""A straightforward numpy Levenberg-Marquardt trainbr: the baseline of ``bench_brnn``.

One network at a time, written as the algorithm reads (``pipeline.train.brnn`` module docstring):
every epoch builds the Jacobian ``J`` (N, P) with numpy, forms ``J'J`` and ``J'e`` with
``@``, raises ``mu`` until ``F`` decreases, then re-estimates ``alpha``, ``beta`` and ``gamma``
from ``(beta J'J + alpha I)^-1`` at the accepted weights. Same initialisation, same stopping
rules in the same order (maximum epochs, minimum gradient, maximum mu), same acceptance test,
float64, so from the same initial weights it follows :func:`pipeline.train.brnn.train_br_batch` to
rounding. Not used by the pipeline.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.train.brnn import EPOCHS, MIN_GRAD, MU, MU_DEC, MU_INC, MU_MAX


def _unpack(theta: np.ndarray, d: int, h: int) -> tuple[np.ndarray, ...]:
    w1 = theta[: h * d].reshape(h, d)
    return w1, theta[h * d : h * d + h], theta[h * d + h : h * d + 2 * h], theta[-1]


def _forward(theta: np.ndarray, x: np.ndarray, h: int) -> np.ndarray:
    w1, b1, w2, b2 = _unpack(theta, x.shape[1], h)
    return np.tanh(x @ w1.T + b1) @ w2 + b2


def _forward_jacobian(theta: np.ndarray, x: np.ndarray, h: int) -> tuple[np.ndarray, np.ndarray]:
    n, d = x.shape
    w1, b1, w2, b2 = _unpack(theta, d, h)
    act = np.tanh(x @ w1.T + b1)
    delta = w2 * (1.0 - act * act)
    jac = np.hstack(
        [(delta[:, :, None] * x[:, None, :]).reshape(n, h * d), delta, act, np.ones((n, 1))]
    )
    return act @ w2 + b2, jac


def train_lm_reference(
    x: np.ndarray,
    target: np.ndarray,
    theta0: np.ndarray,
    hidden_units: int,
    *,
    epochs: int = EPOCHS,
    mu: float = MU,
    mu_dec: float = MU_DEC,
    mu_inc: float = MU_INC,
    mu_max: float = MU_MAX,
    min_grad: float = MIN_GRAD,
) -> dict[str, object]:
    """Train one network (scaled ``x`` (N, d), scaled ``target`` (N,), ``theta0`` (P,))."""
    h = hidden_units
    theta = np.array(theta0, dtype=np.float64)
    n, p = x.shape[0], theta.size
    eye = np.eye(p)
    out, jac = _forward_jacobian(theta, x, h)
    e = out - target
    jtj, jte = jac.T @ jac, jac.T @ e
    ed, ew = float(e @ e), float(theta @ theta)
    gamma = float(p)
    beta = 1.0 if ed == 0 else (n - gamma) / (2.0 * ed)
    beta = 1.0 if beta <= 0 else beta
    alpha = 1.0 if ew == 0 else gamma / (2.0 * ew)
    f_val = beta * ed + alpha * ew
    stop, n_iter, n_trials = "", epochs, 0
    for epoch in range(epochs + 1):
        if epoch == epochs:
            stop = "max_epochs"
        elif 2.0 * math.sqrt(float(jte @ jte)) <= min_grad:
            stop = "min_grad"
        elif mu > mu_max:
            stop = "max_mu"
        if stop:
            n_iter = epoch
            break
        rhs = beta * jte + alpha * theta
        accepted = False
        while mu <= mu_max:
            a_mat = beta * jtj + (mu + alpha) * eye
            try:
                dx = np.linalg.solve(a_mat, -rhs)
            except np.linalg.LinAlgError:
                dx = np.full(p, np.nan)
            theta2 = theta + dx
            e2 = _forward(theta2, x, h) - target
            n_trials += 1
            ed2, ew2 = float(e2 @ e2), float(theta2 @ theta2)
            f2 = beta * ed2 + alpha * ew2
            if f2 < f_val and np.isfinite(dx).all() and math.isfinite(f2):
                theta, ed, ew, f_val = theta2, ed2, ew2, f2
                mu = max(mu * mu_dec, 1e-20)
                accepted = True
                break
            mu *= mu_inc
        if not accepted:
            continue
        out, jac = _forward_jacobian(theta, x, h)
        e = out - target
        jtj, jte = jac.T @ jac, jac.T @ e
        a_inv = np.linalg.inv(beta * jtj + alpha * eye)
        gamma = p - alpha * float(np.trace(a_inv))
        alpha = 1.0 if ew == 0 else gamma / (2.0 * ew)
        beta = 1.0 if ed == 0 else (n - gamma) / (2.0 * ed)
        f_val = beta * ed + alpha * ew
    return {"theta": theta, "F": f_val, "gamma": gamma, "alpha": alpha, "beta": beta,
            "E_D": ed, "n_iter": n_iter, "n_trials": n_trials, "stop_reason": stop}  # fmt: skip
