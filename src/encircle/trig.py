r"""The heading's cosine and sine: one arithmetic for the kernels and the NumPy code.

A vehicle's heading :math:`\theta` grows without bound as it circles, so its cosine
and sine need an argument reduction. :func:`sincos` reduces by :math:`\pi/2`,

.. math:: \theta = n\,\frac{\pi}{2} + y, \qquad |y| \lesssim \frac{\pi}{4},

with :math:`\pi/2` in three parts (Cody and Waite; fdlibm's ``__ieee754_rem_pio2``,
its medium range with the second iteration always taken: a head of 33 bits, then 33
more bits and a tail, so that :math:`n` times either head is exact for
:math:`|n| < 2^{20}`). The remainder is the pair :math:`y = y_0 + y_1`. fdlibm's
kernels (``__kernel_sin``, ``__kernel_cos`` of FreeBSD's msun, minimax fits on
:math:`|y| \le \pi/4`) give :math:`\sin y, \cos y`, and the quadrant
:math:`n \bmod 4` rotates them.

Every operation is a plain IEEE-754 addition, multiplication or floor, with no fused
multiply-add, so the same expressions give the same bits in NumPy (arrays here) and
under Numba (scalars, :mod:`encircle.kernels.trig`, which compiles
:func:`reduce_half_pi` and :func:`kernel_sin_cos` as they are). The compiled loop has
no call and no branch on the data, so the compiler vectorises it; the C library's
``sincos`` is a call per vehicle. The values are within one unit in the last place
of the C library's (``tests/test_trig.py``). Outside :data:`REDUCE_LIMIT`, and where
:math:`\theta` lies so close to a multiple of :math:`\pi/2` that the remainder cancels
more than 45 bits (:data:`CANCEL`; fdlibm takes a third iteration there), and for
non-finite :math:`\theta`, both implementations take the C library's ``sin`` and ``cos``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CANCEL", "REDUCE_LIMIT", "kernel_sin_cos", "library", "reduce_half_pi", "sincos"]

# __kernel_sin: sin(y) ~ y + y^3 (S1 + y^2 (S2 + ... + y^2 S6)) on |y| <= pi/4.
S1 = -1.66666666666666324348e-01
S2 = 8.33333333332248946124e-03
S3 = -1.98412698298579493134e-04
S4 = 2.75573137070700676789e-06
S5 = -2.50507602534068634195e-08
S6 = 1.58969099521155010221e-10
# __kernel_cos: cos(y) ~ 1 - y^2 / 2 + y^4 (C1 + y^2 (C2 + ... + y^2 C6)) on |y| <= pi/4.
C1 = 4.16666666666666019037e-02
C2 = -1.38888888888741095749e-03
C3 = 2.48015872894767294178e-05
C4 = -2.75573143513906633035e-07
C5 = 2.08757232129817482790e-09
C6 = -1.13596475577881948265e-11
# pi/2 = PIO2_1 + PIO2_2 + PIO2_2T: two heads of 33 bits and a tail (fdlibm's).
INVPIO2 = 6.36619772367581382433e-01
PIO2_1 = 1.57079632673412561417e00
PIO2_2 = 6.07710050630396597660e-11
PIO2_2T = 2.02226624879595063154e-21

#: Largest |theta| reduced here, rad: |n| < 2^20 keeps n * PIO2_1 and n * PIO2_2 exact.
REDUCE_LIMIT = 1.6e6
#: |y0| < CANCEL |theta|: the remainder cancelled more than 45 bits (the library's case).
CANCEL = 2.0**-45


def reduce_half_pi(x):
    """(n, y0, y1) with x = n pi/2 + y0 + y1 for |x| < :data:`REDUCE_LIMIT` (float or array)."""
    fn = np.floor(x * INVPIO2 + 0.5)
    t = x - fn * PIO2_1
    w = fn * PIO2_2
    r = t - w
    w = fn * PIO2_2T - ((t - r) - w)
    y0 = r - w
    y1 = (r - y0) - w
    return fn, y0, y1


def kernel_sin_cos(fn, y0, y1):
    """(sin x, cos x) from :func:`reduce_half_pi`'s (n, y0, y1): fdlibm's kernels, in its
    evaluation order, then the quadrant n mod 4 by exact multiplications by 0 and +-1."""
    z = y0 * y0
    ww = z * z
    v = z * y0
    rs = S2 + z * (S3 + z * S4) + z * ww * (S5 + z * S6)
    ks = y0 - ((z * (0.5 * y1 - v * rs) - y1) - v * S1)
    rc = z * (C1 + z * (C2 + z * C3)) + ww * ww * (C4 + z * (C5 + z * C6))
    hz = 0.5 * z
    one_hz = 1.0 - hz
    kc = one_hz + (((1.0 - one_hz) - hz) + (z * rc - y0 * y1))
    q = fn - 4.0 * np.floor(fn * 0.25)  # 0, 1, 2 or 3
    odd = q - 2.0 * np.floor(q * 0.5)  # 0 or 1: the quadrant swaps sine and cosine
    flip_s = 1.0 - 2.0 * np.floor(q * 0.5)  # -1 in quadrants 2 and 3
    m = q + 1.0 - 4.0 * np.floor((q + 1.0) * 0.25)  # the quadrant of x + pi/2
    flip_c = 1.0 - 2.0 * np.floor(m * 0.5)  # -1 in quadrants 1 and 2
    s = flip_s * (odd * kc + (1.0 - odd) * ks)
    c = flip_c * (odd * ks + (1.0 - odd) * kc)
    return s, c


def library(x, y0):
    """Where :func:`sincos` takes the C library's values instead (see the module's text)."""
    return ~((np.abs(x) < REDUCE_LIMIT) & (np.abs(y0) >= CANCEL * np.abs(x)))


def sincos(x: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """(sin x, cos x) elementwise, rad; the compiled kernels' values to the bit."""
    x = np.asarray(x, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        fn, y0, y1 = reduce_half_pi(x)
        s, c = kernel_sin_cos(fn, y0, y1)
        slow = library(x, y0)
        if np.any(slow):
            s = np.array(s)
            c = np.array(c)
            s[slow] = np.sin(x[slow])
            c[slow] = np.cos(x[slow])
    return s, c
