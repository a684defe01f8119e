"""The live estimator's fast path for the seed's three inputs: a closure over the buffers.

:class:`rig.estimator.LiveEstimator` installs the function :func:`make_fast_estimate` returns
as its instance's ``estimate``: three in-range numbers go straight through
:class:`rig.mlp_kernel.PreparedMLP`'s buffers, bound as closure locals (no attribute look-ups,
about 15 % of a call); anything else (arrays, NaN, out of range, extra inputs, stale input, an
exception) is handed to the class method, so the behaviour is exactly the class method's.
Numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rig.mlp_kernel import PreparedMLP

#: Types taken as single readings (numpy scalars included; bool is not a reading).
SCALAR_TYPES = frozenset({float, int, np.float64, np.float32, np.int64, np.int32, np.int8})


def make_fast_estimate(
    k: PreparedMLP,
    lo: list[float],
    hi: list[float],
    stale_after_s: float,
    general: Callable[..., Any],
    result_cls: type,
) -> Callable[..., Any]:
    """``estimate(flexor_mm, extensor_mm, intensity_ratio, *, age_s=None, **extra)``.

    Parameters
    ----------
    k
        The prepared network (three inputs, ``hidden_units > 0``).
    lo, hi
        Training range of each input; inside it the estimate needs no validity work.
    stale_after_s
        Inputs older than this go to ``general`` (which flags them).
    general
        The full estimate (bound :meth:`rig.estimator.LiveEstimator.estimate`).
    result_cls
        The result ``NamedTuple`` (``value, std, valid, reason``).
    """
    dot, tanh, square, sqrt = np.dot, np.tanh, np.square, math.sqrt
    w1b, z, z_neg, pre, act, sq = k.w1b_raw, k.z, k.z_neg, k.pre, k.act, k.sq
    one_sq, zz, gw, cov, g, cg, cg_head = k.one_sq, k.zz, k.gw, k.cov_raw, k.g, k.cg, k.cg_head
    (lo0, lo1, lo2), (hi0, hi1, hi2) = lo, hi
    half, y_min, noise_var = k.half, k.y_min, k.noise_var
    sc = SCALAR_TYPES
    new = tuple.__new__  # a NamedTuple without its generated __new__: half the cost

    def estimate(
        flexor_mm: Any, extensor_mm: Any, intensity_ratio: Any, *, age_s: Any = None, **extra: Any
    ) -> Any:
        if (
            not extra
            and type(flexor_mm) in sc
            and type(extensor_mm) in sc
            and type(intensity_ratio) in sc
            and (age_s is None or (type(age_s) in sc and age_s <= stale_after_s))
            and lo0 <= flexor_mm <= hi0  # NaN fails these: the general path reports it
            and lo1 <= extensor_mm <= hi1
            and lo2 <= intensity_ratio <= hi2
        ):
            try:
                z[0], z[1], z[2] = flexor_mm, extensor_mm, intensity_ratio
                z_neg[0], z_neg[1], z_neg[2] = -flexor_mm, -extensor_mm, -intensity_ratio
                dot(w1b, z, pre)
                tanh(pre, act)
                square(act, sq)
                dot(one_sq, zz, gw)
                dot(cov, g, cg)
                value = (float(cg[-1]) + 1.0) * half + y_min
                std = sqrt(noise_var + float(g.dot(cg_head))) * half
                return new(result_cls, (value, std, True, ""))
            except Exception:  # never raise in the loop: the general path reports it
                pass
        return general(flexor_mm, extensor_mm, intensity_ratio, age_s=age_s, **extra)

    return estimate
