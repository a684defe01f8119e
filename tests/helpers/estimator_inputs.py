"""Hypothesis strategies for what an estimator's inputs may be given, numbers or not."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

#: Scalars of every kind a caller might pass: NaN, inf, huge integers, bools, text, numpy.
SCALARS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-5.0, max_value=5.0),  # inside the training range, often
    st.integers(min_value=-(2**70), max_value=2**70),
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.just(np.float32(0.5)),
    st.just(np.int8(-3)),
    st.just(complex(1.0, 1.0)),
)
#: Arrays of any dtype a caller might pass, 0-d to 2-d, empty included.
ARRAYS = hnp.arrays(
    dtype=st.sampled_from([np.float64, np.float32, np.int64, np.int8, np.bool_, np.complex128]),
    shape=hnp.array_shapes(min_dims=0, max_dims=2, min_side=0, max_side=4),
    elements=None,
)
#: Any value an estimator input might be given, numbers or not.
VALUES = st.one_of(
    SCALARS,
    ARRAYS,
    st.lists(st.floats(min_value=-5.0, max_value=5.0), max_size=4),
    st.just(np.array(["a", "b"], dtype=object)),
    st.just([[1.0], 2.0]),  # ragged
)
