r"""Classical fourth-order Runge-Kutta (exact mode): the tableau, the stage update and the
combination.

The Butcher tableau of the classical method::

     0  |
    1/2 | 1/2
    1/2 |  0   1/2
     1  |  0    0    1
    ----+-------------------
        | 1/6  1/3  1/3  1/6

Only the subdiagonal of A is non-zero, so stage s + 1 starts from
:math:`Y_{s+1} = y + a_{s+1,s}\,dt\,k_s`, and
:math:`y_{n+1} = y + dt/6\,(k_1 + 2 k_2 + 2 k_3 + k_4)`.

Each schedule's exact step runs this tableau as one loop over the stages
(:func:`encircle.kernels.trials.steps_exact`, :func:`encircle.kernels.vehicles.vehicles_exact`):
stage s computes the command at its stage state :math:`Y_s` and target row
``2k + C_HALF[s]`` of the half-step grid, then (s < 4) the slope
:math:`k_s = f(Y_s)` and :math:`Y_{s+1}` (:func:`stage`); after the fourth command,
:math:`k_4` and the combination (:func:`combine`). One copy of the command serves
the four stages, and the first stage's command (at :math:`t_k, y`) is also the one
step k records.
"""

from __future__ import annotations

from ._jit import jit
from .phases import derivative
from .structures import DSTEP, DTH, NCH, TH

__all__ = ["A_SUB", "B_DEN", "B_NUM", "C_HALF", "STAGES", "combine", "stage"]

STAGES = 4
#: Subdiagonal a_{s+1,s} of the tableau's A (its other entries are zero).
A_SUB = (0.5, 0.5, 1.0)
#: Nodes c_s in half-steps: stage s of step k reads target row 2k + C_HALF[s] of the
#: half-step grid.
C_HALF = (0, 1, 1, 2)
#: Weights b_s = B_NUM[s] / B_DEN, kept over the common denominator so the sum is formed
#: as dt/6 (k1 + 2 k2 + 2 k3 + k4).
B_NUM = (1.0, 2.0, 2.0, 1.0)
B_DEN = 6.0


@jit(forceinline=True)
def stage(lo, hi, w, lw, law, fm, filter_on, kout, y, ynext, h):  # type: ignore[no-untyped-def]
    """``kout`` = f(stage) from the command in ``w``; ``ynext`` = ``y`` + ``h`` ``kout``,
    and the heading's increment h omega into ``w[DTH]``.

    ``kout``, ``y``, ``ynext``: (N, NCH).
    """
    derivative(lo, hi, w, lw, law, fm, filter_on, kout)
    for i in range(lo, hi):
        for c in range(NCH):
            inc = h * kout[i, c]
            ynext[i, c] = y[i, c] + inc
            if c == TH:
                # The heading's increment, by which the next stage turns cos and sin
                # (phases.heading).
                w[DTH, i] = inc


@jit(inline="always")
def combine(lo, hi, y, ks, dt, w):  # type: ignore[no-untyped-def]
    """y += dt / 6 (k1 + 2 k2 + 2 k3 + k4), and the heading's increment into ``w[DSTEP]``;
    ``y`` (N, NCH), ``ks`` (>= 4, N, NCH)."""
    for i in range(lo, hi):
        for c in range(NCH):
            acc = B_NUM[0] * ks[0, i, c] + B_NUM[1] * ks[1, i, c]
            acc = acc + B_NUM[2] * ks[2, i, c] + B_NUM[3] * ks[3, i, c]
            inc = (dt / B_DEN) * acc
            y[i, c] = y[i, c] + inc
            if c == TH:
                w[DSTEP, i] = inc  # by which the next step's first stage turns (phases.heading)
