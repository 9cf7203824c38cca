r"""Sine and cosine of a heading (:mod:`encircle.trig`, compiled), of a small angle, and a
heading turned by one.

A heading's cosine and sine come from :func:`sincos`: :mod:`encircle.trig`'s reduction
and polynomials, compiled as they are, so that the NumPy code of the model (the
vehicles, the runtime) has the kernels' values to the bit.

An exact RK4 step takes cos and sin of every vehicle's heading at its four stages.
Stage s > 1 starts from :math:`\theta + \delta_s` with :math:`\delta_s = a_{s,s-1}\,
dt\,\omega` (:mod:`.rk4`), a small angle, so its cosine and sine are the step's
turned by :math:`\delta_s`:

.. math:: \cos(\theta + \delta) = \cos\theta\cos\delta - \sin\theta\sin\delta, \quad
          \sin(\theta + \delta) = \sin\theta\cos\delta + \cos\theta\sin\delta,

with :math:`\cos\delta, \sin\delta` from the two polynomials alone (no reduction, no
tail). A step's first stage turns the last step's by that step's increment in the same
way, except every :data:`.structures.ANCHOR_STEPS`-th step, which takes :func:`sincos`'s
pair: the few units in the last place each turn may add do not accumulate over more
steps than that. The polynomials are fdlibm's kernels (``__kernel_sin``, ``__kernel_cos`` of
FreeBSD's msun, the minimax fits on :math:`|\delta| \le \pi/4` that its ``sin`` and
``cos`` use after reduction): within one unit in the last place of the rounded values
on that interval (``tests/test_kernels.py`` checks them against :func:`math.sin` and
:func:`math.cos`). Each turned value is within a few units in the last place of the
library's value at the rounded stage heading, itself rounded from
:math:`\theta + \delta`: differences far below the RK4 error.
"""

from __future__ import annotations

import math

from .. import trig as _t
from ._jit import jit

__all__ = ["SMALL_ANGLE", "fast_sincos", "library_sincos", "sincos", "small_sincos"]

#: Largest |delta| of the polynomials, rad; a larger turn takes :func:`sincos`.
SMALL_ANGLE = math.pi / 4

reduce_half_pi = jit(forceinline=True)(_t.reduce_half_pi)
kernel_sin_cos = jit(forceinline=True)(_t.kernel_sin_cos)


@jit()
def library_sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) of the C library: a call, kept out of the callers' loops."""
    return math.sin(x), math.cos(x)


@jit(forceinline=True)
def fast_sincos(x: float) -> tuple[float, float, bool]:
    """(sin x, cos x, ok): the reduction and polynomials, with no branch and no call, so
    that a loop of them vectorises; where ``ok`` is False :func:`sincos` takes
    :func:`library_sincos` instead (a caller fixes those in a second loop)."""
    fn, y0, y1 = reduce_half_pi(x)
    s, c = kernel_sin_cos(fn, y0, y1)
    return s, c, abs(x) < _t.REDUCE_LIMIT and abs(y0) >= _t.CANCEL * abs(x)


@jit(forceinline=True)
def sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) as :func:`encircle.trig.sincos`, to the bit."""
    s, c, ok = fast_sincos(x)
    if not ok:
        return library_sincos(x)
    return s, c


@jit(forceinline=True)
def small_sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) for |x| <= :data:`SMALL_ANGLE`: fdlibm's kernels with no tail, in its
    evaluation order."""
    z = x * x
    w = z * z
    r = _t.S2 + z * (_t.S3 + z * _t.S4) + z * w * (_t.S5 + z * _t.S6)
    s = x + z * x * (_t.S1 + z * r)
    rc = z * (_t.C1 + z * (_t.C2 + z * _t.C3)) + w * w * (_t.C4 + z * (_t.C5 + z * _t.C6))
    hz = 0.5 * z
    one_hz = 1.0 - hz
    c = one_hz + (((1.0 - one_hz) - hz) + z * rc)
    return s, c
