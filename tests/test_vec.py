import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from magvla_data.vec import clamp, norm

finite = st.floats(-1e12, 1e12, allow_nan=False)


@given(arrays(np.float64, st.integers(1, 6), elements=finite))
def test_norm_is_numpys_bit_for_bit(v: np.ndarray) -> None:
    assert norm(v) == np.linalg.norm(v) and isinstance(norm(v), float)


@given(st.one_of(finite, st.just(float("nan")), st.just(float("inf"))), finite, finite)
def test_clamp_is_numpys_clip_of_one_number(x: float, a: float, b: float) -> None:
    lo, hi = min(a, b), max(a, b)
    expected = float(np.clip(x, lo, hi))
    assert clamp(x, lo, hi) == expected or (np.isnan(expected) and np.isnan(clamp(x, lo, hi)))
    assert clamp(np.float64(x), lo, hi) == clamp(x, lo, hi) or np.isnan(x)
