r"""Classical fourth-order Runge-Kutta (exact mode): the tableau and the one step driver.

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

:func:`rk4_step` is the step of both schedules; each passes its own three
functions (every vehicle in one call, or parallel sweeps over blocks):

``command(y, w, lw, md, trow, srow, noise, tr, si, scr)``
    The controller at the stage state ``y`` (N, NCH) and target row ``trow``
    (writes the work rows; ``scr`` the trial's safety scratch); see
    :func:`encircle.kernels.trials.exact_command`.
``slope(kout, y, ynext, h, w, lw, md)``
    ``kout`` = f(stage) from the work rows, ``ynext`` = ``y`` + ``h`` ``kout``
    (:func:`stage`).
``finish(y, ks, dt, w, lw, md)``
    The last slope into ``ks[3]``, the combination into ``y`` (:func:`combine`),
    and the first vehicle whose new pose is bad (or -1).
"""

from __future__ import annotations

from ._jit import jit
from .phases import derivative
from .structures import NCH

__all__ = ["A_SUB", "B_DEN", "B_NUM", "C_HALF", "STAGES", "combine", "rk4_step", "stage"]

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
    """``kout`` = f(stage) from the command in ``w``; ``ynext`` = ``y`` + ``h`` ``kout``.

    ``kout``, ``y``, ``ynext``: (N, NCH).
    """
    derivative(lo, hi, w, lw, law, fm, filter_on, kout)
    for i in range(lo, hi):
        for c in range(NCH):
            ynext[i, c] = y[i, c] + h * kout[i, c]


@jit(inline="always")
def combine(lo, hi, y, ks, dt):  # type: ignore[no-untyped-def]
    """y += dt / 6 (k1 + 2 k2 + 2 k3 + k4); ``y`` (N, NCH), ``ks`` (>= 4, N, NCH)."""
    for i in range(lo, hi):
        for c in range(NCH):
            acc = B_NUM[0] * ks[0, i, c] + B_NUM[1] * ks[1, i, c]
            acc = acc + B_NUM[2] * ks[2, i, c] + B_NUM[3] * ks[3, i, c]
            y[i, c] = y[i, c] + (dt / B_DEN) * acc


@jit(inline="always")
def rk4_step(command, slope, finish, k, y, ks, w, lw, md, tgt, dt, srow, noise, tr, si, scr):  # type: ignore[no-untyped-def]
    """Advance ``y`` from t_k to t_k + dt; returns the first bad vehicle, or -1.

    The command at (t_k, y), stage 1, is already in the work rows (it is also what
    step k records). ``ks`` (STAGES + 1, N, NCH): the slopes k_1 ... k_4, then the
    stage state. ``tgt``: the target table on the half-step grid. The measurement
    (``srow``, ``noise``, sample ``si``) is held over the step. Inlined, so that
    ``command``, ``slope`` and ``finish`` are bound at compile time.
    """
    ystage = ks[STAGES]
    for s in range(STAGES - 1):
        slope(ks[s], y, ystage, A_SUB[s] * dt, w, lw, md)
        command(ystage, w, lw, md, tgt[2 * k + C_HALF[s + 1]], srow, noise, tr, si, scr)
    return finish(y, ks, dt, w, lw, md)
