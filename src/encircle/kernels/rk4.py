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
:math:`k_s = f(Y_s)` (:func:`encircle.kernels.phases.derivative`) and :math:`Y_{s+1}`
(:func:`stage`); after the fourth command, :math:`k_4` and the combination
(:func:`combine`). One copy of the command serves the four stages, and the first
stage's command (at :math:`t_k, y`) is also the one step k records.

The integrator knows the state's width (``NCH`` channels per vehicle) and nothing of
the model: the caller computes the slopes, and names the one channel whose increments
it keeps (the heading's, by which the next stage's or step's command turns its cos and
sin).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

from numba import types
from numba.core.extending import intrinsic
from numba.core.imputils import impl_ret_borrowed
from numba.np.arrayobj import make_array, populate_array

from ._jit import jit
from .structures import NCH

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


@intrinsic
def _flat_view(typingctx, a):
    """A C-contiguous array's 1-D view of all its elements, in memory order.

    ``reshape`` gives the same view through a call to Numba's C helper, at every step;
    this only relabels the array's data pointer, size and meminfo.
    """
    if not isinstance(a, types.Array) or a.layout != "C":
        return None
    flat = types.Array(a.dtype, 1, "C")

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, args[0])
        dst = make_array(flat)(context, builder)
        populate_array(
            dst,
            data=src.data,
            shape=[src.nitems],
            strides=[src.itemsize],
            itemsize=src.itemsize,
            meminfo=src.meminfo,
            parent=src.parent,
        )
        return impl_ret_borrowed(context, builder, flat, dst._getvalue())

    return flat(a), codegen


#: :func:`_flat_view` as the kernels call it, with the one argument (Numba passes the
#: typing context).
_flat = cast(Callable[[Any], Any], _flat_view)


@jit(forceinline=True)
def stage(lo, hi, kout, y, ynext, h, keep, kept):
    """``ynext`` = ``y`` + ``h`` ``kout`` on vehicles lo..hi, and channel ``keep``'s
    increments h ``kout[i, keep]`` into ``kept[i]``.

    ``kout`` (the stage's slope), ``y``, ``ynext``: (N, NCH); ``kept`` (N,). Vehicle by
    vehicle rather than as :func:`combine`'s flat loop, which measured slower here on
    Case 1: its vector loads read ``kout`` right after the slope's element-by-element
    stores.
    """
    for i in range(lo, hi):
        for c in range(NCH):
            inc = h * kout[i, c]
            ynext[i, c] = y[i, c] + inc
            if c == keep:
                kept[i] = inc


@jit(inline="always")
def combine(lo, hi, y, slopes, dt, keep, kept):
    """y += dt / 6 (k1 + 2 k2 + 2 k3 + k4) on vehicles lo..hi, and channel ``keep``'s
    increments into ``kept[i]``; ``y`` (N, NCH), ``slopes`` (>= 4, N, NCH), both C-contiguous,
    ``kept`` (N,)."""
    yf = _flat(y)
    k1 = _flat(slopes[0])
    k2 = _flat(slopes[1])
    k3 = _flat(slopes[2])
    k4 = _flat(slopes[3])
    # Vehicles lo..hi are one run of the arrays' memory: a flat loop over it vectorises,
    # where a loop over the vehicles' seven channels did not.
    for e in range(lo * NCH, hi * NCH):
        yf[e] = yf[e] + _increment(k1[e], k2[e], k3[e], k4[e], dt)
    for i in range(lo, hi):
        kept[i] = _increment(
            slopes[0, i, keep], slopes[1, i, keep], slopes[2, i, keep], slopes[3, i, keep], dt
        )


@jit(forceinline=True)
def _increment(k1, k2, k3, k4, dt):
    """dt / 6 (k1 + 2 k2 + 2 k3 + k4), with the weights B_NUM / B_DEN, in one order."""
    acc = B_NUM[0] * k1 + B_NUM[1] * k2
    acc = acc + B_NUM[2] * k3 + B_NUM[3] * k4
    return (dt / B_DEN) * acc
