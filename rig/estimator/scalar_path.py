"""The live estimator's scalar fast path: one reading in, one estimate out, in Python floats.

Numbers inside the training range and not stale take it: the inputs picked and checked in C, the
prior on float lists (:class:`ScalarPrior`), the network in one compiled call (or
:class:`~rig.estimator.mlp.PreparedMLP`'s numpy calls; none where the prior's weight is 0), then
the weight, the shift and the session fit (:class:`ScalarFit`) in the general path's order.
Anything else goes to the general path. :func:`make_scalar_estimate` builds one target's
``estimate``; :class:`~rig.estimator.EstimatorBank` uses the same pieces for every target.
See docs/artifacts.md ("The scalar fast path").
"""

from __future__ import annotations

import bisect
import math
import operator
import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from rig.estimator import mlp
from rig.estimator.mlp import PreparedMLP, native_evaluate
from rig.estimator.session_calibration import SessionFit
from rig.features import KinematicPrior

#: Types taken as single readings (numpy scalars included; bool is not a reading).
SCALAR_TYPES = frozenset({float, int, np.float64, np.float32, np.int64, np.int32, np.int8})

#: The readings the fast path takes: those whose arithmetic with Python floats is float64
#: (a numpy float32 would keep the prior in float32; it takes the general path, which converts).
FAST_TYPES = SCALAR_TYPES - {np.float32}


def fast_admission(
    lo: tuple[float, ...], hi: tuple[float, ...], stale_after_s: float
) -> Callable[[tuple[Any, ...], Any], bool]:
    """Whether a call takes a fast path: ``accepts(v, age_s)`` with ``v`` the picked inputs.

    Every input a plain number (:data:`FAST_TYPES`) inside ``[lo, hi]`` (NaN fails), and the
    reading no older than ``stale_after_s``; anything else goes to the general path, which
    reports it. One rule for every fast path, whichever targets it serves.
    """
    lo, hi = tuple(lo), tuple(hi)  # lo + v, v + hi: both bounds in one C loop
    sc, le = FAST_TYPES, operator.le
    issuper = sc.issuperset

    def accepts(v: tuple[Any, ...], age_s: Any) -> bool:
        return (
            issuper(map(type, v))
            and all(map(le, lo + v, v + hi))
            and (age_s is None or (type(age_s) in sc and age_s <= stale_after_s))
        )

    return accepts


#: A NamedTuple without its generated ``__new__``: half the cost of building the result.
_new = tuple.__new__


def picker(keys: tuple[Any, ...] | list[Any]) -> Callable[[Any], tuple[Any, ...]]:
    """``d -> tuple(d[k] for k in keys)`` by ``operator.itemgetter`` (a tuple for one key too)."""
    if len(keys) == 1:
        get = operator.itemgetter(keys[0])
        return lambda d: (get(d),)
    return operator.itemgetter(*keys)


class ScalarPrior:
    """A :class:`~rig.features.KinematicPrior` on floats picked from a tuple of inputs.

    ``positions`` are where the prior's inputs (``prior.inputs``: flexor, extensor and, with the
    stretch, the two stretches) sit in the tuple. :meth:`total` is the prior's total flexion,
    :meth:`__call__` its target; both with the arithmetic of ``KinematicPrior.scalar``.
    """

    def __init__(self, prior: KinematicPrior, positions: list[int]) -> None:
        self.prior = prior
        self.grid, self.flexor_tab, self.extensor_tab = (
            prior._grid,
            prior._flexor_tab,
            prior._extensor_tab,
        )
        self.stretch = prior.stretch
        self.positions = tuple(positions)
        self.joint = prior._joint
        self.spread = prior._spread
        #: Priors with the same key give the same total for the same tuple (a bank computes it
        #: once): the geometry, the stretch rule and where the travels are read.
        self.key = (repr(prior.finger), self.stretch, self.positions)

    def total(self, values: tuple[Any, ...]) -> float:
        """The nominal total flexion, deg, for finite travels (``np.interp`` of each travel on
        its table, :func:`rig.features._interp`'s arithmetic, inline: two calls less)."""
        p = self.positions
        f, e = values[p[0]], values[p[1]]
        if self.stretch:
            f = f - values[p[2]]
            e = e + values[p[3]]
        grid, xp = self.grid, self.flexor_tab
        i = _bisect(xp, f)
        if 0 < i < len(xp):
            x0 = xp[i - 1]
            t_f = grid[i - 1] + (f - x0) * (grid[i] - grid[i - 1]) / (xp[i] - x0)
        else:
            t_f = grid[0] if i == 0 else grid[-1]
        xp = self.extensor_tab
        i = _bisect(xp, e)
        if 0 < i < len(xp):
            x0 = xp[i - 1]
            t_e = grid[i - 1] + (e - x0) * (grid[i] - grid[i - 1]) / (xp[i] - x0)
        else:
            t_e = grid[0] if i == 0 else grid[-1]
        return 0.5 * (t_f + t_e)

    def __call__(self, values: tuple[Any, ...]) -> float:
        total = self.total(values)
        return total if self.joint is None else self.spread(total)[self.joint]


_bisect = bisect.bisect_right


class ScalarFit:
    """:meth:`rig.estimator.session_calibration.SessionFit.apply` for one float.

    A value touches two hat functions (``i``, ``i + 1``) of the curve and the same two of the
    loop's half-width (times the direction), so the design row has four non-zero entries and
    the quadratic form a dozen terms, folded per segment: no arrays.
    """

    def __init__(self, fit: SessionFit) -> None:
        if len(fit.knots) < 2:
            raise ValueError("ScalarFit: a session fit needs at least two knots")
        self.knots = [float(k) for k in fit.knots]
        self.n = n = len(self.knots)
        w = [float(v) for v in fit.weights]
        c = [[float(v) * fit.cov_scale**2 for v in row] for row in fit.cov]
        # Per segment (knots i, j = i + 1; their loop columns n + i, n + j): the weights and
        # the quadratic form's terms folded once (scaled, off-diagonals doubled), so a call
        # does one bisect and a few dozen float operations.
        self._segments = [
            (self.knots[i], 1.0 / (self.knots[i + 1] - self.knots[i]),
             w[i], w[i + 1], w[n + i], w[n + i + 1],
             c[i][i], 2.0 * c[i][i + 1], c[i + 1][i + 1],
             c[n + i][n + i], 2.0 * c[n + i][n + i + 1], c[n + i + 1][n + i + 1],
             2.0 * c[i][n + i], 2.0 * (c[i][n + i + 1] + c[i + 1][n + i]),
             2.0 * c[i + 1][n + i + 1])
            for i in range(n - 1)
        ]  # fmt: skip
        self.residual_var = fit.residual_sd**2
        self._lo, self._hi = self.knots[0], self.knots[-1]

    def __call__(self, value: float, net_std: float, direction: Any) -> tuple[float, float]:
        """Calibrated ``(value, std)`` at a finite deployed ``value`` (raises on a non-number
        direction: the caller's general path handles it)."""
        x = value if value > self._lo else self._lo  # np.clip to the knots' range
        if x > self._hi:
            x = self._hi
        i = bisect.bisect_right(self.knots, x) - 1
        n2 = self.n - 2
        k, inv_w, wi, wj, vi, vj, cii, cij2, cjj, dii, dij2, djj, eii2, eij2, ejj2 = self._segments[
            0 if i < 0 else (n2 if i > n2 else i)
        ]
        t = (x - k) * inv_w
        a = 1.0 - t
        d = float(direction) if math.isfinite(direction) else 0.0
        loop = a * (a * dii + t * dij2) + t * t * djj
        cross = a * (a * eii2 + t * eij2) + t * t * ejj2
        quad = a * (a * cii + t * cij2) + t * t * cjj + d * (d * loop + cross)
        var = quad + self.residual_var + net_std * net_std
        return value + (a * wi + t * wj + d * (a * vi + t * vj)), math.sqrt(var)


def fit_spec(fit: ScalarFit | None) -> tuple[Any, ...] | None:
    """A session fit as the compiled last step takes it (``rig.estimator._native.Finish``)."""
    if fit is None:
        return None
    segments = [v for segment in fit._segments for v in segment]
    return (fit.knots, segments, fit.residual_var)


def prior_spec(prior: ScalarPrior, joints: bool) -> tuple[Any, ...]:
    """A scalar prior as the compiled last step takes it; ``joints``: it splits the total too."""
    spread = None
    if joints:
        js = prior.spread
        spread = (js.lo, js.hi, js.weights, js._first, js.lo_total, js.hi_total)
    return (
        list(prior.positions),
        bool(prior.stretch),
        list(prior.grid),
        list(prior.flexor_tab),
        list(prior.extensor_tab),
        spread,
    )


def native_finish(
    names: tuple[str, ...] | None,
    result_cls: type,
    priors: list[tuple[Any, ...]],
    specs: list[tuple[Any, ...]],
) -> Callable[[tuple[Any, ...], Any, Any], Any] | None:
    """The compiled priors and last step of the fast path, or None without the extension.

    ``finish(values, nets_out, direction)``: ``priors`` (:func:`prior_spec`) read ``values``,
    and their values are laid out per prior: its total, then its three joints if it splits
    them. ``specs`` per target are ``(ni, bi, half, y_min, adjusted, weight, shift_var,
    fit_spec)``: its network's output at ``nets_out[ni]`` (its variance after it; -1: no
    network), its prior value at place ``bi`` (-1: none), and the arithmetic of
    :func:`make_scalar_estimate`'s last step. Returns ``{name: result}`` (with ``names``) or
    the one target's result.
    """
    if mlp.NATIVE is None:
        return None
    return mlp.NATIVE.Finish(names, result_cls, priors, specs).finish


#: The inputs a call may give by position, in this order (the thesis's three).
POSITIONAL = ("flexor_mm", "extensor_mm", "intensity_ratio")


def join(args: tuple[Any, ...], inputs: dict[str, Any]) -> dict[str, Any]:
    """The positional inputs (:data:`POSITIONAL`) joined to the named ones; raises on more than
    three or one given both ways (the general path then says which)."""
    if len(args) > 3 or any(n in inputs for n in POSITIONAL[: len(args)]):
        raise TypeError("inputs mixed up by position and name")
    named = dict(zip(POSITIONAL, args, strict=False))
    named.update(inputs)
    return named


def make_scalar_estimate(
    k: PreparedMLP,
    reads: tuple[str, ...],
    n_net: int,
    lo: list[float],
    hi: list[float],
    stale_after_s: float,
    prior: ScalarPrior | None,
    use_network: bool,
    final: tuple[bool, float, float, ScalarFit | None],
    out_range: tuple[float, float],
    general: Callable[..., Any],
    result_cls: type,
) -> Callable[..., Any]:
    """``estimate(*args, age_s=None, **inputs)``: the fast path for numbers by name inside the
    training range, ``general(args, inputs, age_s)`` for everything else.

    Parameters
    ----------
    k
        The target's prepared network; ``reads`` every input the estimate reads, the
        network's ``n_net`` first (then the session fit's ``direction`` where the network does
        not take it), ``lo``/``hi`` the network inputs' training range.
    prior
        The target's prior on the picked inputs, or None.
    use_network
        False when the network's weight is 0 (its value and std do not reach the estimate).
    final
        ``(adjusted, weight, shift_var, fit)``: with ``adjusted`` (a prior, a session shift or
        a calibration) the estimate is ``base + weight * value`` with the std ``sqrt((weight *
        std)^2 + shift_var)``, then the session fit; otherwise the network's own.
    out_range
        The estimates the fast path gives (the training labels' range and margin); any other
        goes to the general path, which says why it is invalid.
    general
        The general estimate (never raises), for every call the fast path does not take.
    result_cls
        The result ``NamedTuple`` (``value, std, valid, reason``).
    """
    pick = picker(reads)
    n_read = len(reads)
    # The inputs past the network's (the direction of a fit): any finite number.
    lo = [*lo, *([-math.inf] * (n_read - n_net))]
    hi = [*hi, *([math.inf] * (n_read - n_net))]
    accepts = fast_admission(lo, hi, stale_after_s)
    tanh, square, sqrt = np.tanh, np.square, math.sqrt
    native = native_evaluate([k], [list(range(n_net))], n_read) if use_network else None
    net = use_network and k.h > 0
    linear = use_network and k.h == 0
    z, zz, g = k.z, k.zz, k.g
    # Bound ``ndarray.dot``: ``np.dot`` dispatches through ``__array_function__`` first.
    cov_dot, g_dot = k.cov_raw.dot, g.dot
    if net:
        w_dot, pre, act, sq, sq_dot, gw = k.w1b_raw.dot, k.pre, k.act, k.sq, k.one_sq.dot, k.gw
    # Our own ``C g`` buffer with the quadratic form after it: the mean (its last row) and
    # ``g' C g`` side by side, read back by one ``tolist``.
    n_p = g.size
    buf = np.empty(n_p + 2)
    cg, cg_head, quad, tail = buf[: n_p + 1], buf[:n_p], buf[n_p + 1 :].reshape(()), buf[n_p:]
    half, y_min, noise_var = k.half, k.y_min, k.noise_var
    adjusted, weight, shift_var, fit = final
    out_lo, out_hi = out_range
    scale = weight != 1.0
    # The raw inputs and their negatives in one C call (rows of ``zz``: ``[x, 1]``, ``[-x, -1]``;
    # the second row's -1 is left as it is).
    write, neg = struct.Struct(f"{2 * n_net + 1}d").pack_into, operator.neg
    new = _new
    d = n_net
    # The fit's direction: read (and checked by the admission) where there is a fit.
    di = reads.index("direction") if fit is not None else -1
    joint = None if prior is None else prior.joint
    bi = -1 if prior is None else (0 if joint is None else 1 + joint)
    spec = (0 if native is not None else -1, bi, half, y_min, adjusted, weight, shift_var,
            fit_spec(fit), out_lo, out_hi)  # fmt: skip
    priors = [] if prior is None else [prior_spec(prior, joint is not None)]
    finish = native_finish(None, result_cls, priors, [spec])
    if finish is not None:  # the extension is there: native too, wherever the network counts
        # Compiled: the network pass and the last step are one call each.

        def compiled(*args: Any, age_s: Any = None, **inputs: Any) -> Any:
            try:
                v = pick(join(args, inputs) if args else inputs)  # by name: the documented form
                if accepts(v, age_s):
                    return finish(
                        v, None if native is None else native(v), v[di] if di >= 0 else 0.0
                    )
            except Exception:  # never raise in the loop: the general path reports it
                pass
            return general(args, inputs, age_s)

        return compiled

    def estimate(*args: Any, age_s: Any = None, **inputs: Any) -> Any:
        try:
            v = pick(join(args, inputs) if args else inputs)
            if accepts(v, age_s):
                base = 0.0 if prior is None else prior(v)
                if net:
                    x = v[:d] if n_read > d else v
                    write(zz, 0, *x, 1.0, *map(neg, x))  # [x, 1; -x] into zz
                    w_dot(z, pre)
                    tanh(pre, act)
                    square(act, sq)
                    sq_dot(zz, gw)
                    cov_dot(g, cg)
                    g_dot(cg_head, quad)
                    out, var = tail.tolist()
                    value = (out + 1.0) * half + y_min
                    std = sqrt(noise_var + var) * half
                elif linear:
                    for j in range(d):
                        z[j] = v[j]
                    out, var = k.evaluate()
                    value = (out + 1.0) * half + y_min
                    std = sqrt(var) * half
                else:
                    value = std = 0.0
                if adjusted:  # rig.estimator._adjusted's arithmetic, then the fit
                    value = base + weight * value
                    if scale:
                        std = weight * std
                    std = sqrt(std * std + shift_var)
                    if fit is not None:
                        value, std = fit(value, std, v[di])
                if out_lo <= value <= out_hi:
                    return new(result_cls, (value, std, True, ""))
        except Exception:  # never raise in the loop: the general path reports it
            pass
        return general(args, inputs, age_s)

    return estimate
