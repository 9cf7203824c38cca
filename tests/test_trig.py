"""encircle.trig: the heading's cosine and sine, within one ulp of the C library's."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.trig import CANCEL, REDUCE_LIMIT, library, reduce_half_pi, sincos


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got - want) / np.spacing(np.abs(want))


@settings(max_examples=300, deadline=None)
@given(x=st.floats(-REDUCE_LIMIT, REDUCE_LIMIT))
def test_within_one_ulp_of_the_library(x: float) -> None:
    s, c = sincos(x)
    assert abs(float(s) - math.sin(x)) <= math.ulp(math.sin(x))
    assert abs(float(c) - math.cos(x)) <= math.ulp(math.cos(x))


def test_within_one_ulp_on_every_scale() -> None:
    """A million headings per scale, from a milliradian to the reduction's limit."""
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1.0, 10.0, 1e3, REDUCE_LIMIT):
        x = rng.uniform(-scale, scale, 10**6)
        s, c = sincos(x)
        assert _ulps(s, np.sin(x)).max() <= 1.0, scale
        assert _ulps(c, np.cos(x)).max() <= 1.0, scale


def test_the_quadrants_and_the_multiples_of_half_pi() -> None:
    """n pi/2 for every quadrant, and just off it: where the remainder cancels, the
    polynomials still hold to one ulp, or the library's values are taken."""
    k = np.arange(-(2**20) + 1, 2**20, 97)
    x = np.concatenate([k * (math.pi / 2), k * (math.pi / 2) + 1e-9, np.arange(-8, 9) * 0.5])
    s, c = sincos(x)
    assert _ulps(s, np.sin(x)).max() <= 1.0
    assert _ulps(c, np.cos(x)).max() <= 1.0
    _, y0, _ = reduce_half_pi(x)
    assert np.all(np.abs(y0) <= math.pi / 4 + 1e-12)


def test_the_library_outside_the_reduction() -> None:
    """Past the limit and for non-finite headings, the library's values themselves."""
    x = np.array([REDUCE_LIMIT, -2e6, 1e12, -1e300, np.nan, np.inf, -np.inf])
    s, c = sincos(x)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(s, np.sin(x))
        np.testing.assert_array_equal(c, np.cos(x))
        _, y0, _ = reduce_half_pi(x)
    assert library(x, y0).all()
    # Inside, with the remainder not cancelled, the library is not called.
    inside = np.array([0.3, -2.0, 1e5, -1.5e6])
    assert not library(inside, reduce_half_pi(inside)[1]).any()
    assert CANCEL == 2.0**-45


def test_scalars_and_shapes() -> None:
    s, c = sincos(0.5)
    assert np.shape(s) == () and float(s) == math.sin(0.5) and float(c) == math.cos(0.5)
    x = np.linspace(-10, 10, 12).reshape(3, 4)
    s, c = sincos(x)
    assert s.shape == c.shape == (3, 4)
    np.testing.assert_allclose(s * s + c * c, 1.0, rtol=0, atol=4e-16)
