r"""Sine and cosine of a small angle, and a heading turned by one.

An exact RK4 step takes cos and sin of every vehicle's heading at its four stages.
Stage s > 1 starts from :math:`\theta + \delta_s` with :math:`\delta_s = a_{s,s-1}\,
dt\,\omega` (:mod:`.rk4`), a small angle, so its cosine and sine are the step's
turned by :math:`\delta_s`:

.. math:: \cos(\theta + \delta) = \cos\theta\cos\delta - \sin\theta\sin\delta, \quad
          \sin(\theta + \delta) = \sin\theta\cos\delta + \cos\theta\sin\delta,

with :math:`\cos\delta, \sin\delta` from two short polynomials instead of the library's
``sincos`` (a call, its argument reduction, and registers saved around it in the hot
loop). A step's first stage turns the last step's by that step's increment in the same
way, except every :data:`.structures.ANCHOR_STEPS`-th step, which takes the library's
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

from ._jit import jit

__all__ = ["SMALL_ANGLE", "small_sincos"]

#: Largest |delta| of the polynomials, rad; a larger turn takes the library's sincos.
SMALL_ANGLE = math.pi / 4

# __kernel_sin: sin(x) ~ x + x^3 (S1 + x^2 (S2 + ... + x^2 S6)) on |x| <= pi/4.
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
# __kernel_cos: cos(x) ~ 1 - x^2 / 2 + x^4 (C1 + x^2 (C2 + ... + x^2 C6)) on |x| <= pi/4.
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11


@jit(forceinline=True)
def small_sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) for |x| <= :data:`SMALL_ANGLE`, in fdlibm's evaluation order."""
    z = x * x
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    s = x + z * x * (_S1 + z * r)
    rc = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    one_hz = 1.0 - hz
    c = one_hz + (((1.0 - one_hz) - hz) + z * rc)
    return s, c
