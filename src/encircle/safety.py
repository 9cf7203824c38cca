r"""A decentralized safety filter on the virtual points: barrier half-planes and their 2-D QP.

With :math:`[v, \omega]^T = B(\theta)^{-1} u` the virtual point
:math:`p_i = r_{vv,i} = r_i + R(\theta_i) r_d` of a unicycle moves exactly as
:math:`\dot p_i = u_i`, a single integrator in the plane. A control barrier
function :math:`h(p)` on the virtual points therefore gives constraints that are
*linear* in the input: half-planes :math:`a^T u_i \ge b` in
:math:`\mathbb R^2`. Each vehicle filters its nominal (enclosing) input by

.. math:: u_i = \operatorname*{arg\,min}_u \|u - u_{nom,i}\|^2
          \quad\text{s.t.}\quad a_k^T u \ge b_k,\ k < m,

one half-plane per sensed vehicle, one for the target, one per static obstacle
and four for the speed limits. The QP is two-dimensional with a handful of
half-planes and is solved exactly by enumeration (:func:`solve_qp2`).

Barrier functions, with :math:`d` the point distance between vehicles, :math:`d_0`
around the target :math:`r_{obj}` and :math:`\rho_o + \mu` around an obstacle of
radius :math:`\rho_o` (:math:`\mu = \rho + |r_d|` the body margin):

.. math:: h_{ij} = \|p_i - p_j\|^2 - d^2, \quad
          h_{i0} = \|p_i - r_{obj}\|^2 - d_0^2, \quad
          h_{io} = \|p_i - c_o\|^2 - (\rho_o + \mu)^2,

each enforced through :math:`\dot h \ge -\gamma h` (continuous time) or through its
sampled form (:func:`sampled_distances`). The pair condition is shared: each of
the two vehicles takes half (:func:`pair_halfplane`), so that no vehicle needs
another's input (Wang, Ames and Egerstedt, *Safety barrier certificates for
collisions-free multirobot systems*, IEEE T-RO 2017).

The kernel building blocks (the ``*_halfplane(s)`` functions, :func:`arc_deviation_bound`,
:func:`team_deviation_bound`, :func:`sampled_distances` and :func:`solve_qp2`) are
written with scalar arithmetic and loops over arrays the caller allocates, so that
they compile under ``numba.njit`` unchanged (also with ``_nrt=False``, as the step
kernels do); :func:`filter_inputs` is the team filter built from them in Python, the
reference for a compiled one. The module imports nothing of encircle but
:mod:`encircle.errors`. ``docs/safety.md`` has the derivations and what the
guarantee covers.

Units: positions and distances in m, inputs and velocities in m/s, angles in rad,
rates in rad/s, periods in s, barrier gains :math:`\gamma` in 1/s.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any, NamedTuple

import numpy as np

from .errors import ScenarioError

__all__ = [
    "CONSTRAINED",
    "INFEASIBLE",
    "SAMPLED_STEP",
    "SAMPLED_TURN",
    "UNCHANGED",
    "SafetyConstants",
    "SampledForm",
    "arc_deviation_bound",
    "check_distance",
    "check_formation",
    "default_distance",
    "detect_deadlock",
    "escape_update",
    "filter_inputs",
    "formation_feasibility",
    "neighbour_pairs",
    "obstacle_halfplane",
    "pair_halfplane",
    "roundabout_input",
    "sampled_distances",
    "sampled_form",
    "solve_qp2",
    "solve_qp2_compiled",  # noqa: F822 (made on first use: __getattr__)
    "speed_halfplanes",
    "target_halfplane",
    "team_deviation_bound",
]


class SafetyConstants(NamedTuple):
    """The safety filter's constants of a run, the kernels' and a runtime agent's
    (:func:`encircle.plan.safety_constants`), and those of the body metrics.

    Distances are those the half-planes use: the scenario's in exact mode, tightened
    by the arc bound (:func:`sampled_distances`) in sampled mode.
    """

    on: int  # filter the inputs
    bodies: int  # compute the body metrics (smallest separations, overlapping pairs)
    coll2: float  # (2 rho)^2: body centres closer than 2 rho overlap, m^2
    d_pair: float  # point distance of the pair half-planes, m
    d_target: float  # point distance of the target half-plane, m
    gamma: float  # barrier gain (kappa / T_s in sampled mode), 1/s
    sensing2: float  # squared sensing radius, m^2
    grid: int  # 1: neighbours by a cell list (large teams), 0: by a loop over all pairs
    cell: float  # side of the cells (the sensing radius), m
    obs: np.ndarray  # (K, 3) obstacles [cx, cy, radius + margin, tightened], m
    vcap: float  # |v| limit of the QP: v_max, or in sampled mode a cap when unset, m/s
    wcap: float  # |omega| limit of the QP likewise, rad/s
    stall_speed: float  # a vehicle slower than this relative to the target stalls, m/s
    stall_error: float  # ... while its |C1| exceeds this, m
    stall_steps: int  # steps of a stall that make a deadlock
    escape: int  # 1: the deadlock escape of escape_update
    demand: float  # a nominal input this fast relative to the target asks for motion, m/s
    escape_steps: int  # consecutive stalled commands (steps, or ticks) that start an escape


#: :func:`solve_qp2` status: the nominal input satisfies every half-plane and is returned as is.
UNCHANGED = 0
#: :func:`solve_qp2` status: the nominal input was moved to the closest feasible point.
CONSTRAINED = 1
#: :func:`solve_qp2` status: the half-planes have no common point; the relaxed fallback was used.
INFEASIBLE = 2

# Relative tolerance of the feasibility test of a candidate: candidates lie on
# constraint lines up to rounding, so an exact test would reject the true minimiser.
_TOL = 1e-9
# |det| below this (relative to the two normals) makes two constraint lines parallel.
_PARALLEL = 1e-12


# ------------------------------------------------------------------ half-planes
def pair_halfplane(
    xi: float, yi: float, xj: float, yj: float, distance: float, gamma: float
) -> tuple[float, float, float]:
    r"""Vehicle i's share of the pair barrier condition with vehicle j.

    With :math:`h_{ij} = \|p_i - p_j\|^2 - d^2` and
    :math:`\dot h_{ij} = 2 (p_i - p_j)^T (u_i - u_j)`, the pair condition
    :math:`\dot h_{ij} \ge -\gamma h_{ij}` is split as

    .. math:: 2 (p_i - p_j)^T u_i \ge -\tfrac{\gamma}{2} h_{ij} \quad (\text{vehicle } i),
              \qquad 2 (p_j - p_i)^T u_j \ge -\tfrac{\gamma}{2} h_{ij} \quad (\text{vehicle } j).

    Adding the two gives :math:`2 (p_i - p_j)^T u_i - 2 (p_i - p_j)^T u_j \ge -\gamma h_{ij}`,
    which is the pair condition, because :math:`h_{ij} = h_{ji}` and
    :math:`p_j - p_i = -(p_i - p_j)`. So if both vehicles satisfy their halves the
    pair satisfies its condition, and neither half contains the other vehicle's
    input. Both vehicles must hold the constraint: a common sensing radius makes
    sensing symmetric.

    Parameters
    ----------
    xi, yi : float
        Virtual point :math:`p_i` of the vehicle that filters, m.
    xj, yj : float
        Virtual point :math:`p_j` of the sensed vehicle, m.
    distance : float
        Point distance :math:`d`, m.
    gamma : float
        Barrier gain :math:`\gamma`, 1/s; the sampled form uses :math:`\kappa / T_s`
        (see :func:`sampled_distances`).

    Returns
    -------
    ax, ay, b : float
        The half-plane :math:`a^T u_i \ge b`, with :math:`a = 2 (p_i - p_j)` (m) and
        :math:`b = -\gamma h_{ij} / 2` (m²/s).
    """
    dx = xi - xj
    dy = yi - yj
    h = dx * dx + dy * dy - distance * distance
    return 2.0 * dx, 2.0 * dy, -0.5 * gamma * h


def target_halfplane(
    x: float,
    y: float,
    tx: float,
    ty: float,
    tvx: float,
    tvy: float,
    distance: float,
    gamma: float,
) -> tuple[float, float, float]:
    r"""The target barrier condition of one vehicle, the target moving.

    With :math:`h_{i0} = \|p_i - r_{obj}\|^2 - d_0^2` and
    :math:`\dot h_{i0} = 2 (p_i - r_{obj})^T (u_i - \dot r_{obj})`, the condition
    :math:`\dot h_{i0} \ge -\gamma h_{i0}` reads

    .. math:: 2 (p_i - r_{obj})^T u_i \ge 2 (p_i - r_{obj})^T \dot r_{obj} - \gamma h_{i0}.

    The target does not cooperate, so the vehicle takes the whole condition.

    Parameters
    ----------
    x, y : float
        Virtual point :math:`p_i`, m.
    tx, ty : float
        Target position :math:`r_{obj}`, m.
    tvx, tvy : float
        Target velocity :math:`\dot r_{obj}`, m/s.
    distance : float
        Point distance :math:`d_0` from the target, m.
    gamma : float
        Barrier gain, 1/s.

    Returns
    -------
    ax, ay, b : float
        :math:`a = 2 (p_i - r_{obj})`, :math:`b = a^T \dot r_{obj} - \gamma h_{i0}`.
    """
    dx = x - tx
    dy = y - ty
    h = dx * dx + dy * dy - distance * distance
    ax = 2.0 * dx
    ay = 2.0 * dy
    return ax, ay, ax * tvx + ay * tvy - gamma * h


def obstacle_halfplane(
    x: float, y: float, cx: float, cy: float, radius: float, margin: float, gamma: float
) -> tuple[float, float, float]:
    r"""The barrier condition of one vehicle and a static disc obstacle.

    .. math:: h_{io} = \|p_i - c\|^2 - (\rho_o + \mu)^2, \qquad
              2 (p_i - c)^T u_i \ge -\gamma h_{io}.

    The body centre is :math:`|r_d|` from the virtual point, so
    :math:`\|p_i - c\| \ge \rho_o + \rho + |r_d|` keeps the body disc of radius
    :math:`\rho` off the obstacle: use the margin :math:`\mu = \rho + |r_d|`,
    half of :func:`default_distance`.

    Parameters
    ----------
    x, y : float
        Virtual point, m.
    cx, cy : float
        Obstacle centre, m.
    radius : float
        Obstacle radius :math:`\rho_o`, m.
    margin : float
        Margin :math:`\mu` added to the radius, m.
    gamma : float
        Barrier gain, 1/s.

    Returns
    -------
    ax, ay, b : float
        :math:`a = 2 (p_i - c)`, :math:`b = -\gamma h_{io}`.
    """
    dx = x - cx
    dy = y - cy
    r = radius + margin
    return 2.0 * dx, 2.0 * dy, -gamma * (dx * dx + dy * dy - r * r)


def speed_halfplanes(
    theta: float,
    alpha: float,
    beta: float,
    v_max: float,
    omega_max: float,
    a: np.ndarray,
    b: np.ndarray,
    k: int,
) -> int:
    r"""The speed limits :math:`|v| \le v_{max}`, :math:`|\omega| \le \omega_{max}` as half-planes.

    :math:`[v, \omega]^T = B(\theta)^{-1} u` is linear in :math:`u`:

    .. math:: \omega = r_\omega^T u, \quad r_\omega = [-\sin\theta, \cos\theta] / \alpha, \qquad
              v = r_v^T u, \quad r_v = [\cos\theta, \sin\theta] + \beta\, r_\omega,

    so the box of admissible :math:`[v, \omega]` is a parallelogram in the plane of
    :math:`u`: :math:`\pm r_v^T u \ge -v_{max}`, :math:`\pm r_\omega^T u \ge -\omega_{max}`.
    With these in the QP the kernels' saturation after :math:`B^{-1}` has nothing
    left to cut, also after the infeasible fallback (which keeps every :math:`b_k \le 0`).
    All four have :math:`b < 0`: :math:`u = 0` satisfies them strictly.

    Parameters
    ----------
    theta : float
        Heading, rad.
    alpha, beta : float
        Offset :math:`r_d`, m; ``alpha`` nonzero.
    v_max, omega_max : float
        Limits, m/s and rad/s; ``math.inf`` (or any non-finite or non-positive value)
        leaves that limit out.
    a : numpy.ndarray, shape (m_max, 2)
        Normals, written in rows ``k, k + 1, ...``.
    b : numpy.ndarray, shape (m_max,)
        Offsets, written likewise.
    k : int
        First row to write.

    Returns
    -------
    int
        The next free row: ``k`` plus the number of half-planes written (0, 2 or 4).
    """
    c = math.cos(theta)
    s = math.sin(theta)
    wx = -s / alpha
    wy = c / alpha
    # Row 0 of B^-1 gives v = n_v . u, row 1 omega = n_w . u; each finite limit is a slab.
    for j in range(2):
        limit = v_max if j == 0 else omega_max
        nx = c + beta * wx if j == 0 else wx
        ny = s + beta * wy if j == 0 else wy
        if limit > 0.0 and limit < math.inf:
            a[k, 0] = nx
            a[k, 1] = ny
            b[k] = -limit
            a[k + 1, 0] = -nx
            a[k + 1, 1] = -ny
            b[k + 1] = -limit
            k += 2
    return k


# ------------------------------------------------------------------ sampled form
def arc_deviation_bound(v: float, omega: float, offset_norm: float, period: float) -> float:
    r"""Bound of the virtual point's departure from its straight line over one hold period.

    With :math:`[v, \omega]` held from a tick, :math:`\dot\theta = \omega` and
    :math:`\dot p = B(\theta)[v, \omega]^T = R(\theta)\, w` with the constant body-frame
    vector :math:`w = [v - \omega\beta,\ \omega\alpha]`. So the virtual point's
    velocity keeps its length :math:`|u| = |w|` and turns at rate :math:`\omega`:
    :math:`\dot p(t) = R(\omega t)\, u`, with :math:`u = \dot p(0)`. Its departure from
    the line :math:`p(0) + t u` (the integrator model of the filter) is

    .. math:: \delta(t) = \int_0^t (R(\omega s) - I)\, u \,ds, \qquad
              \|\delta(t)\| \le |u| \int_0^t \min(|\omega| s, 2)\, ds
              \le |u|\, t \min\!\left(\tfrac{|\omega| t}{2}, 2\right),

    since :math:`\|R(\phi) - I\| = 2|\sin(\phi/2)| \le \min(|\phi|, 2)`. With
    :math:`|u| \le |v| + |\omega| |r_d|` and :math:`t \le T_s`:

    .. math:: \varepsilon = (|v| + |\omega| |r_d|)\, T_s \min\!\left(\tfrac{|\omega| T_s}{2},
              2\right),

    second order in :math:`T_s` (:math:`|u||\omega| T_s^2 / 2`). The exact
    :math:`\|\delta(t)\|` grows monotonically in :math:`t`, so the bound over the
    period is the bound at its end.

    Parameters
    ----------
    v : float
        Held linear speed, m/s.
    omega : float
        Held angular speed, rad/s.
    offset_norm : float
        :math:`|r_d|`, m.
    period : float
        Hold period :math:`T_s`, s.

    Returns
    -------
    float
        :math:`\varepsilon`, m.
    """
    w = abs(omega)
    return (abs(v) + w * offset_norm) * period * min(0.5 * w * period, 2.0)


def team_deviation_bound(
    v_max: float, omega_max: float, offset_norm: float, period: float
) -> float:
    r""":func:`arc_deviation_bound` at the speed limits: a bound for every vehicle.

    The bound increases in :math:`|v|` and :math:`|\omega|`, so with the speed
    limits in the QP (:func:`speed_halfplanes`) it holds for every vehicle at every
    tick. Without limits there is no a priori bound (``math.inf`` is returned).
    """
    if not (math.isfinite(v_max) and math.isfinite(omega_max)):
        return math.inf
    # The formula of arc_deviation_bound, repeated so that this compiles on its own.
    return (v_max + omega_max * offset_norm) * period * min(0.5 * omega_max * period, 2.0)


#: Sampled mode without ``v_max`` (``omega_max``): the filter caps |v| at SAMPLED_STEP
#: safety distances per tick and |omega| at SAMPLED_TURN rad per tick, so that the arcs
#: between ticks have a bound (:func:`team_deviation_bound`) to tighten the distances by.
SAMPLED_STEP = 1.0
SAMPLED_TURN = 0.5


class SampledForm(NamedTuple):
    """The sampled barrier form of a team's distances (:func:`sampled_form`)."""

    v_cap: float  # |v| limit the QP imposes, m/s
    omega_cap: float  # |omega| limit the QP imposes, rad/s
    deviation: float  # eps, a vehicle's departure from its line over a hold, m
    target_deviation: float  # eps_0, the target's departure over a hold, m
    gamma: float  # 1 / T_s, 1/s
    distance: float  # d_2 of a pair (deviation 2 eps), m
    target_distance: float  # d_2 of the target (deviation eps + eps_0), m


def sampled_form(
    distance: float,
    target_distance: float,
    offset_norm: float,
    period: float,
    v_max: float | None,
    omega_max: float | None,
    target_deviation: float,
) -> SampledForm:
    r"""The distances the sampled filter puts in its half-planes (:math:`\kappa = 1`).

    The speed limits are ``v_max`` and ``omega_max``, each capped at
    :data:`SAMPLED_STEP` :math:`d / T_s` and :data:`SAMPLED_TURN` :math:`/ T_s`;
    :math:`\varepsilon` is :func:`team_deviation_bound` at those limits, and
    :func:`sampled_distances` tightens the pair distance by :math:`2\varepsilon` and
    the target distance by :math:`\varepsilon + \varepsilon_0`, with
    :math:`\gamma = 1 / T_s`.

    Parameters
    ----------
    distance, target_distance : float
        :math:`d` and :math:`d_0`, m.
    offset_norm : float
        :math:`|r_d|`, m.
    period : float
        :math:`T_s`, s.
    v_max, omega_max : float or None
        The vehicles' limits, m/s and rad/s (None: none).
    target_deviation : float
        :math:`\varepsilon_0`, m (:meth:`encircle.targets.Target.hold_departure`).
    """
    vcap = SAMPLED_STEP * distance / period
    wcap = SAMPLED_TURN / period
    vcap = vcap if v_max is None else min(float(v_max), vcap)
    wcap = wcap if omega_max is None else min(float(omega_max), wcap)
    eps = team_deviation_bound(vcap, wcap, offset_norm, period)
    return SampledForm(
        v_cap=vcap,
        omega_cap=wcap,
        deviation=eps,
        target_deviation=float(target_deviation),
        gamma=1.0 / period,
        distance=sampled_distances(distance, 2.0 * eps, 1.0)[1],
        target_distance=sampled_distances(target_distance, eps + target_deviation, 1.0)[1],
    )


def sampled_distances(distance: float, deviation: float, kappa: float) -> tuple[float, float]:
    r"""Tightened distances of the sampled (discrete-time) barrier form.

    Between ticks each point follows its linear model :math:`q(t) = p_k + t u`
    (the target: :math:`r_k + t \dot r_k`) up to a deviation; let :math:`e` bound the
    sum of the two points' deviations over the period (:math:`2\varepsilon` for a pair,
    :math:`\varepsilon + \varepsilon_0` for the target, :math:`\varepsilon` for an
    obstacle). Put

    .. math:: d_1 = d + e, \qquad d_2^2 = d_1^2 + e (2 d_1 + e) / \kappa, \quad 0 < \kappa \le 1,

    and apply the continuous half-plane with distance :math:`d_2` and gain
    :math:`\gamma = \kappa / T_s`, i.e. :math:`2 \Delta^T \Delta u \ge -\kappa h_2 / T_s`
    with :math:`h_2 = \|\Delta\|^2 - d_2^2` (each vehicle of a pair takes half). Because
    :math:`\|\Delta + t \Delta u\|^2 \ge \|\Delta\|^2 + 2 t \Delta^T \Delta u` (the
    quadratic term is never negative), the model separation on :math:`0 \le t \le T_s`
    satisfies

    .. math:: \|\Delta_q(t)\|^2 \ge \|\Delta\|^2 - \kappa \tfrac{t}{T_s} h_2
              \ge \min(\|\Delta\|^2, d_2^2),

    and at :math:`t = T_s` it is at least :math:`(1 - \kappa)\|\Delta\|^2 + \kappa d_2^2`
    when :math:`h_2 < 0`. If the tick separation is at least :math:`d_1`, the true
    separation (within :math:`e` of the model's) is therefore at least :math:`d_1 - e = d`
    at every instant of the period and at least :math:`d_2 - e \ge d_1` or
    :math:`\sqrt{(1-\kappa) d_1^2 + \kappa d_2^2} - e = d_1` at the next tick: the tick
    separation :math:`\ge d_1` is invariant and :math:`d` holds at every ``dt`` point.

    Parameters
    ----------
    distance : float
        :math:`d`, the distance that must hold at every instant, m.
    deviation : float
        :math:`e`, m.
    kappa : float
        Discrete barrier rate :math:`\kappa \in (0, 1]` (1: reach the boundary in one tick).

    Returns
    -------
    tick_distance : float
        :math:`d_1`, the separation kept at the ticks, m.
    constraint_distance : float
        :math:`d_2`, the distance to put in the half-plane, m.
    """
    d1 = distance + deviation
    return d1, math.sqrt(d1 * d1 + deviation * (2.0 * d1 + deviation) / kappa)


# ------------------------------------------------------------------ the 2-D QP
def solve_qp2(u_nom: np.ndarray, a: np.ndarray, b: np.ndarray, m: int) -> tuple[float, float, int]:
    r"""Exact minimiser of :math:`\|u - u_{nom}\|^2` s.t. :math:`a_k^T u \ge b_k`, k < m, in 2-D.

    If :math:`u_{nom}` is feasible it is the answer (:data:`UNCHANGED`). Otherwise
    the minimiser of the strictly convex objective over the (closed, convex)
    feasible polygon lies on its boundary: in the relative interior of an edge,
    where it is the projection of :math:`u_{nom}` onto that edge's line (with
    :math:`a_k^T u_{nom} < b_k`, the sign of a positive multiplier), or at a vertex,
    the intersection of two lines. Every candidate is tested against all
    half-planes and the feasible one closest to :math:`u_{nom}` is returned
    (:data:`CONSTRAINED`): :math:`O(m^3)` operations, no allocation.

    No feasible candidate means the half-planes have no common point
    (:data:`INFEASIBLE`). The fallback is then the same minimiser for the relaxed
    half-planes :math:`a_k^T u \ge \min(b_k, 0)`, which always contain
    :math:`u = 0`: every constraint that standing still satisfies (speed limits,
    vehicles and obstacles outside their distance, :math:`b_k \le 0`) is kept
    exactly, and each of the others (:math:`b_k > 0`, a barrier that demands motion)
    is weakened to "do not move against it" (:math:`a_k^T u \ge 0`).

    Feasibility of a candidate is tested with a relative tolerance of
    ``1e-9 (1 + |b_k| + |a_k0 u_0| + |a_k1 u_1|)``; :math:`u_{nom}` is tested exactly.
    A half-plane with :math:`a_k = 0` is either void (:math:`b_k \le 0`) or empty.

    Parameters
    ----------
    u_nom : numpy.ndarray, shape (2,)
        Nominal input, m/s.
    a : numpy.ndarray, shape (m_max, 2)
        Normals in the first ``m`` rows.
    b : numpy.ndarray, shape (m_max,)
        Offsets in the first ``m`` entries.
    m : int
        Number of half-planes, ``0 <= m <= m_max``.

    Returns
    -------
    ux, uy : float
        The filtered input, m/s (as two numbers, so that nothing is allocated).
    status : int
        :data:`UNCHANGED`, :data:`CONSTRAINED` or :data:`INFEASIBLE`.
    """
    x0 = u_nom[0]
    y0 = u_nom[1]
    # Sweep 0 solves the problem as given, sweep 1 the relaxed fallback. One function
    # with no calls (other than math) so that numba compiles it unchanged.
    for sweep in range(2):
        feasible = True
        for k in range(m):
            bk = b[k] if sweep == 0 else min(b[k], 0.0)
            if a[k, 0] * x0 + a[k, 1] * y0 < bk:
                feasible = False
                break
        if feasible:
            return x0, y0, UNCHANGED if sweep == 0 else INFEASIBLE
        best = math.inf
        bx = 0.0
        by = 0.0
        # Candidates: the projection of u_nom onto line k (l == k, only when u_nom
        # violates it) and the vertex of lines k and l (l > k).
        for k in range(m):
            akx = a[k, 0]
            aky = a[k, 1]
            bk = b[k] if sweep == 0 else min(b[k], 0.0)
            nk2 = akx * akx + aky * aky
            for l in range(k, m):
                if l == k:
                    if nk2 == 0.0:
                        continue
                    t = (bk - (akx * x0 + aky * y0)) / nk2
                    if t <= 0.0:
                        continue
                    cx = x0 + t * akx
                    cy = y0 + t * aky
                else:
                    alx = a[l, 0]
                    aly = a[l, 1]
                    bl = b[l] if sweep == 0 else min(b[l], 0.0)
                    det = akx * aly - aky * alx
                    if det * det <= _PARALLEL * _PARALLEL * nk2 * (alx * alx + aly * aly):
                        continue
                    cx = (bk * aly - aky * bl) / det
                    cy = (akx * bl - bk * alx) / det
                dist = (cx - x0) * (cx - x0) + (cy - y0) * (cy - y0)
                if dist >= best:
                    continue
                ok = True
                for n in range(m):
                    bn = b[n] if sweep == 0 else min(b[n], 0.0)
                    px = a[n, 0] * cx
                    py = a[n, 1] * cy
                    if px + py < bn - _TOL * (1.0 + abs(bn) + abs(px) + abs(py)):
                        ok = False
                        break
                if ok:
                    best = dist
                    bx = cx
                    by = cy
        if best < math.inf:
            return bx, by, CONSTRAINED if sweep == 0 else INFEASIBLE
    # Only reached if rounding rejected every candidate of the relaxed set, which
    # contains u = 0.
    return 0.0, 0.0, INFEASIBLE


@cache
def _compiled() -> tuple[Any, Any]:
    """:func:`solve_qp2` and the cell list's pair search compiled by numba (cached on disk),
    made on first use: every scenario imports this module, and a process that never
    filters (a runtime agent without the filter) then loads no numba."""
    import numba

    # ``_nrt`` is a real but undocumented njit option (numba's stubs do not list it).
    qp = numba.njit(cache=True, nogil=True, _nrt=False)(solve_qp2)  # type: ignore[call-overload]
    return qp, numba.njit(cache=True, nogil=True)(_hash_grid_pairs)


def __getattr__(name: str) -> Any:
    """``solve_qp2_compiled``: :func:`solve_qp2` compiled by numba (no reference counting,
    cached on disk), the same arithmetic, the same results to the last bit."""
    if name == "solve_qp2_compiled":
        return _compiled()[0]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ------------------------------------------------------------------ cell list
def _hash_grid_pairs(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    n = points.shape[0]
    if n < 2:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    # Cells slightly larger than the radius: a pair within the radius then lies in
    # the same or adjacent cells despite the rounding of the cell coordinates.
    cell = radius * (1.0 + 1e-9)
    r2 = radius * radius
    xmin = points[0, 0]
    ymin = points[0, 1]
    for i in range(1, n):
        xmin = min(xmin, points[i, 0])
        ymin = min(ymin, points[i, 1])
    cx = np.empty(n, np.int64)
    cy = np.empty(n, np.int64)
    for i in range(n):
        cx[i] = np.int64(math.floor((points[i, 0] - xmin) / cell))
        cy[i] = np.int64(math.floor((points[i, 1] - ymin) / cell))
    # Spatial hashing of the occupied cells into a table of >= 2n buckets (a grid
    # over the bounding box could have far more cells than points); a bucket is
    # filled by a counting sort, points in increasing index.
    size = 1
    while size < 2 * n:
        size *= 2
    mask = size - 1
    key = np.empty(n, np.int64)
    start = np.zeros(size + 1, np.int64)
    for i in range(n):
        key[i] = ((cx[i] * 73856093) ^ (cy[i] * 19349663)) & mask
        start[key[i] + 1] += 1
    for k in range(size):
        start[k + 1] += start[k]
    fill = start[:size].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        order[fill[key[i]]] = i
        fill[key[i]] += 1
    # Two passes over the same search: count, then write.
    total = 0
    pi = np.empty(0, np.int64)
    pj = np.empty(0, np.int64)
    for sweep in range(2):
        if sweep == 1:
            pi = np.empty(total, np.int64)
            pj = np.empty(total, np.int64)
        w = 0
        for i in range(n):
            first = w
            for ox in range(-1, 2):
                gx = cx[i] + ox
                if gx < 0:
                    continue
                for oy in range(-1, 2):
                    gy = cy[i] + oy
                    if gy < 0:
                        continue
                    g = ((gx * 73856093) ^ (gy * 19349663)) & mask
                    for idx in range(start[g], start[g + 1]):
                        j = order[idx]
                        # Other cells hashed to this bucket are skipped: each j is
                        # found once, from its own cell.
                        if j <= i or cx[j] != gx or cy[j] != gy:
                            continue
                        dx = points[i, 0] - points[j, 0]
                        dy = points[i, 1] - points[j, 1]
                        if dx * dx + dy * dy <= r2:
                            if sweep == 1:
                                pi[w] = i
                                pj[w] = j
                            w += 1
            if sweep == 1:
                # Insertion sort of this vehicle's partners: the output order is fixed.
                for p in range(first + 1, w):
                    v = pj[p]
                    q = p - 1
                    while q >= first and pj[q] > v:
                        pj[q + 1] = pj[q]
                        q -= 1
                    pj[q + 1] = v
        total = w
    return pi, pj


def neighbour_pairs(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    r"""All pairs of points within ``radius`` of each other, by a uniform grid (cell list).

    Points are binned into square cells of side (just over) ``radius``; a pair
    within the radius lies in the same or adjacent cells, so each point is compared
    only with the points of its 3 x 3 block of cells. The occupied cells are hashed
    into a table of at least 2N buckets, so memory and time are linear in N
    (expected, for a bounded number of points per cell, which the safety distance
    itself enforces when the radius is a few distances).

    Parameters
    ----------
    points : numpy.ndarray, shape (N, 2)
        Finite positions, m.
    radius : float
        Positive, finite radius, m; a pair with
        :math:`(x_i - x_j)^2 + (y_i - y_j)^2 \le r^2` is included.

    Returns
    -------
    i, j : numpy.ndarray of int64, shape (P,)
        The pairs with ``i < j``, sorted by ``i`` then ``j``.

    Raises
    ------
    ValueError
        On non-finite points, a non-positive or non-finite radius, or points spread
        over more than 1e15 radii (cell indices would overflow).
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points: got shape {pts.shape}, expected (N, 2)")
    if not (math.isfinite(radius) and radius > 0.0):
        raise ValueError(f"radius: got {radius!r}, expected a positive finite number")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: got non-finite values, expected finite positions")
    if len(pts) and float(np.ptp(pts, axis=0).max()) > 1e15 * radius:
        raise ValueError("points: spread over more than 1e15 radii, expected a bounded team")
    return _compiled()[1](pts, float(radius))


# ------------------------------------------------------------------ the team filter
def filter_inputs(
    points: np.ndarray,
    u_nom: np.ndarray,
    *,
    distance: float,
    sensing_radius: float,
    gamma: float = 1.0,
    target: np.ndarray | None = None,
    target_velocity: np.ndarray | None = None,
    target_distance: float = 0.0,
    obstacles: np.ndarray | None = None,
    margin: float | None = None,
    headings: np.ndarray | None = None,
    offset: tuple[float, float] = (1.0, 0.0),
    v_max: float = math.inf,
    omega_max: float = math.inf,
    period: float | None = None,
    kappa: float = 1.0,
    deviation: float = 0.0,
    target_deviation: float = 0.0,
    escaping: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    r"""The decentralized safety filter of a whole team (reference implementation).

    Vehicle i collects one :func:`pair_halfplane` per vehicle within
    ``sensing_radius`` of it (:func:`neighbour_pairs`; graph neighbour or not, from
    true positions), one :func:`target_halfplane`, one :func:`obstacle_halfplane`
    per obstacle and :func:`speed_halfplanes`, and solves its QP with
    :func:`solve_qp2_compiled`. No vehicle uses another's input.

    Continuous form (``period=None``): :math:`\dot h \ge -\gamma h` with the given
    distances. Sampled form (``period`` = :math:`T_s`): :math:`\gamma = \kappa / T_s`
    and every distance tightened to its :math:`d_2` of :func:`sampled_distances`,
    with combined deviations :math:`2\varepsilon` (pairs), :math:`\varepsilon + \varepsilon_0`
    (target) and :math:`\varepsilon` (obstacles), ``deviation`` = :math:`\varepsilon`
    (e.g. :func:`team_deviation_bound`) and ``target_deviation`` = :math:`\varepsilon_0`.

    Parameters
    ----------
    points : numpy.ndarray, shape (N, 2)
        Virtual points, m.
    u_nom : numpy.ndarray, shape (N, 2)
        Nominal inputs, m/s.
    distance : float
        Pair distance :math:`d`, m.
    sensing_radius : float
        Sensing radius, m; must exceed the (tightened) pair distance, plus the
        largest relative displacement over a period in the sampled form.
    gamma : float
        Barrier gain of the continuous form, 1/s.
    target, target_velocity : numpy.ndarray, shape (2,), optional
        Target position (m) and velocity (m/s); no target constraint if ``None``.
    target_distance : float
        :math:`d_0`, m.
    obstacles : numpy.ndarray, shape (K, 3), optional
        Rows ``[cx, cy, radius]``, m.
    margin : float, optional
        Obstacle margin :math:`\mu`, m; default ``distance / 2``.
    headings : numpy.ndarray, shape (N,), optional
        Headings, rad; needed for the speed limits.
    offset : tuple of float
        :math:`r_d = [\alpha, \beta]`, m.
    v_max, omega_max : float
        Speed limits (m/s, rad/s); ``math.inf`` for none.
    period, kappa, deviation, target_deviation : float
        Sampled form, see above.
    escaping : numpy.ndarray of bool, shape (N,), optional
        Vehicles whose nominal input is first turned by :func:`roundabout_input`
        (the deadlock escape of :func:`escape_update`; needs ``target``).

    Returns
    -------
    u : numpy.ndarray, shape (N, 2)
        Filtered inputs, m/s.
    status : numpy.ndarray of int64, shape (N,)
        :data:`UNCHANGED`, :data:`CONSTRAINED` or :data:`INFEASIBLE` per vehicle.
    """
    if headings is None and (math.isfinite(v_max) or math.isfinite(omega_max)):
        raise ValueError("headings: got None, expected the headings to apply the speed limits")
    pts = np.asarray(points, dtype=float)
    nom = np.asarray(u_nom, dtype=float)
    n = len(pts)
    obs = np.zeros((0, 3)) if obstacles is None else np.asarray(obstacles, dtype=float)
    mu = 0.5 * distance if margin is None else margin
    alpha, beta = offset
    if period is None:
        g = gamma
        d_pair = distance
        d_target = target_distance
        obstacle_d = obs[:, 2] + mu
    else:
        g = kappa / period
        d_pair = sampled_distances(distance, 2.0 * deviation, kappa)[1]
        d_target = sampled_distances(target_distance, deviation + target_deviation, kappa)[1]
        obstacle_d = np.array(
            [sampled_distances(r + mu, deviation, kappa)[1] for r in obs[:, 2]], dtype=float
        )
    pi, pj = neighbour_pairs(pts, sensing_radius) if n > 1 else (np.empty(0, int),) * 2
    # Sensing is symmetric: each pair appears in both vehicles' lists.
    src = np.concatenate([pi, pj])
    dst = np.concatenate([pj, pi])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    bounds = np.searchsorted(src, np.arange(n + 1))
    has_target = target is not None
    tgt = np.zeros(2) if target is None else np.asarray(target, dtype=float)
    tvel = np.zeros(2) if target_velocity is None else np.asarray(target_velocity, dtype=float)
    m_max = int(np.max(np.diff(bounds), initial=0)) + 1 + len(obs) + 4
    a = np.zeros((m_max, 2))
    b = np.zeros(m_max)
    out = np.empty((n, 2))
    status = np.empty(n, dtype=np.int64)
    for i in range(n):
        x, y = pts[i]
        u_i = nom[i]
        if escaping is not None and escaping[i] and has_target:
            u_i = np.array(
                roundabout_input(x, y, tgt[0], tgt[1], tvel[0], tvel[1], nom[i, 0], nom[i, 1])
            )
        k = 0
        for j in dst[bounds[i] : bounds[i + 1]]:
            a[k, 0], a[k, 1], b[k] = pair_halfplane(x, y, pts[j, 0], pts[j, 1], d_pair, g)
            k += 1
        if has_target:
            a[k, 0], a[k, 1], b[k] = target_halfplane(
                x, y, tgt[0], tgt[1], tvel[0], tvel[1], d_target, g
            )
            k += 1
        for o in range(len(obs)):
            # The tightened obstacle distance is passed as the radius, margin 0.
            a[k, 0], a[k, 1], b[k] = obstacle_halfplane(
                x, y, obs[o, 0], obs[o, 1], obstacle_d[o], 0.0, g
            )
            k += 1
        if headings is not None:
            k = speed_halfplanes(float(headings[i]), alpha, beta, v_max, omega_max, a, b, k)
        ux, uy, st = _compiled()[0](u_i, a, b, k)
        out[i, 0] = ux
        out[i, 1] = uy
        status[i] = st
    return out, status


# ------------------------------------------------------------------ deadlock escape
def roundabout_input(
    x: float, y: float, tx: float, ty: float, tvx: float, tvy: float, ux: float, uy: float
) -> tuple[float, float]:
    r"""A nominal input turned onto the counterclockwise tangent about the target.

    With :math:`\Delta = p_i - r_{obj}` and the nominal input relative to the target
    :math:`w = u_{nom} - \dot r_{obj}`, the escape input keeps the relative speed and
    takes the direction of the counterclockwise tangent :math:`J \Delta / \|\Delta\|`,
    :math:`J = [[0, -1], [1, 0]]`:

    .. math:: u_{esc} = \dot r_{obj} + \|w\|\, J \Delta / \|\Delta\|,

    so that :math:`\Delta^T (u_{esc} - \dot r_{obj}) = 0` (no approach to the target)
    and :math:`\Delta \times (u_{esc} - \dot r_{obj}) = \|w\| \|\Delta\| \ge 0`. Every
    escaping vehicle turns the same way round the common centre (a roundabout), so two
    escaping vehicles never meet head on. It is a *nominal* input: the filter still
    applies every constraint to it. At :math:`\Delta = 0` the nominal is returned.

    Parameters
    ----------
    x, y : float
        Virtual point :math:`p_i`, m.
    tx, ty, tvx, tvy : float
        Target position (m) and velocity (m/s).
    ux, uy : float
        Nominal input, m/s.

    Returns
    -------
    ex, ey : float
        :math:`u_{esc}`, m/s.
    """
    dx = x - tx
    dy = y - ty
    r = math.sqrt(dx * dx + dy * dy)
    if r == 0.0:
        return ux, uy
    wx = ux - tvx
    wy = uy - tvy
    s = math.sqrt(wx * wx + wy * wy) / r
    return tvx - s * dy, tvy + s * dx


def escape_update(
    count: int,
    escaping: int,
    status: int,
    point: tuple[float, float],
    target: tuple[float, float, float, float],
    nominal: tuple[float, float],
    filtered: tuple[float, float],
    stall_speed: float,
    demand: float,
    steps: int,
) -> tuple[int, int]:
    r"""One update of a vehicle's deadlock escape (a right-of-way rule round the target).

    A vehicle *stalls* at a command when the filter changed its input
    (``status`` not :data:`UNCHANGED`), its nominal input asks for motion relative to
    the target, :math:`\|u_{nom} - \dot r_{obj}\| \ge` ``demand``, and the filtered input
    gives almost none, :math:`\|u - \dot r_{obj}\| \le` ``stall_speed``. The counter
    counts consecutive stalls. After ``steps`` of them a vehicle whose nominal input
    would take it *clockwise* round the target,
    :math:`\Delta \times (u_{nom} - \dot r_{obj}) < 0` with :math:`\Delta = p_i - r_{obj}`,
    escapes: its nominal input is replaced by :func:`roundabout_input` (counterclockwise)
    until its own nominal input turns counterclockwise too (it has passed the point
    opposite its goal), when the escape ends. A stalled vehicle whose nominal is
    already counterclockwise keeps its course: it has the right of way, and the
    vehicles blocking it are the ones that yield.

    The rule changes the nominal input only, never the constraints, so the filtered
    input satisfies every half-plane whatever the escape state (the guarantees of the
    filter are unchanged); it uses only what the filter already uses (the vehicle's own
    inputs and the target's position and velocity).

    Parameters
    ----------
    count : int
        Consecutive stalls so far.
    escaping : int
        1 while escaping, else 0.
    status : int
        The filter's status of this command.
    point : pair of float
        Virtual point :math:`p_i`, m.
    target : 4 floats
        Target position (m) and velocity (m/s), ``(x, y, vx, vy)``.
    nominal : pair of float
        The vehicle's own nominal input (before any escape), m/s.
    filtered : pair of float
        The filtered input, m/s.
    stall_speed, demand : float
        Thresholds, m/s.
    steps : int
        Consecutive stalls that start an escape (at least 1).

    Returns
    -------
    count, escaping : int
        The new state.
    """
    tx, ty, tvx, tvy = target
    wx = nominal[0] - tvx
    wy = nominal[1] - tvy
    clockwise = (point[0] - tx) * wy - (point[1] - ty) * wx < 0.0
    if escaping:
        return 0, 1 if clockwise else 0
    fx = filtered[0] - tvx
    fy = filtered[1] - tvy
    stalled = (
        status != UNCHANGED
        and fx * fx + fy * fy <= stall_speed * stall_speed
        and wx * wx + wy * wy >= demand * demand
    )
    if not stalled:
        return 0, 0
    count += 1
    if count >= steps and clockwise:
        return 0, 1
    return count, 0


# ------------------------------------------------------------------ feasibility
def default_distance(robot_radius: float, offset: tuple[float, float] | np.ndarray) -> float:
    r"""The smallest safe point distance :math:`d = 2 (\rho + |r_d|)`.

    The body centre is :math:`r_i = p_i - R(\theta_i) r_d`, :math:`|r_d|` from its
    virtual point, so :math:`\|r_i - r_j\| \ge \|p_i - p_j\| - 2 |r_d|`: points at
    least :math:`2(\rho + |r_d|)` apart keep body discs of radius :math:`\rho` apart
    whatever the headings.

    Parameters
    ----------
    robot_radius : float
        Body radius :math:`\rho`, m.
    offset : pair of float
        :math:`r_d = [\alpha, \beta]`, m.

    Returns
    -------
    float
        :math:`d`, m.
    """
    return 2.0 * (robot_radius + math.hypot(float(offset[0]), float(offset[1])))


def check_distance(
    distance: float | None,
    robot_radius: float,
    offset: tuple[float, float] | np.ndarray,
    *,
    path: str = "safety.distance",
) -> float:
    r"""Validate an explicit point distance, or return :func:`default_distance` for ``None``.

    Parameters
    ----------
    distance : float or None
        Requested point distance, m.
    robot_radius : float
        Body radius, m (non-negative).
    offset : pair of float
        :math:`r_d`, m.
    path : str
        Key path named in the error.

    Returns
    -------
    float
        The distance to use, m.

    Raises
    ------
    ScenarioError
        If ``robot_radius`` is negative or not finite, or ``distance`` is not finite
        or below :math:`2(\rho + |r_d|)`, with the reason in the message.
    """
    if not (math.isfinite(robot_radius) and robot_radius >= 0.0):
        raise ScenarioError(
            "safety.robot_radius", f"got {robot_radius!r}, expected a non-negative number"
        )
    least = default_distance(robot_radius, offset)
    if distance is None:
        return least
    if not math.isfinite(distance):
        raise ScenarioError(path, f"got {distance!r}, expected a finite number")
    if distance < least:
        norm = math.hypot(float(offset[0]), float(offset[1]))
        raise ScenarioError(
            path,
            f"got {distance!r}, expected at least 2 (robot_radius + |offset|) = "
            f"2 ({robot_radius:g} + {norm:g}) = {least:g} m: each body centre is |offset| "
            "from its virtual point, so closer virtual points let the bodies overlap",
        )
    return float(distance)


def formation_feasibility(
    radius: float,
    n: float,
    distance: float,
    target_distance: float,
    offset: tuple[float, float] | np.ndarray,
    obstacles: np.ndarray | None = None,
    *,
    centers: np.ndarray | None = None,
    margin: float | None = None,
    speed: float = 0.0,
    gamma: float = math.inf,
    form: SampledForm | None = None,
) -> dict[str, object]:
    r"""Whether the enclosing circle itself satisfies the safety constraints.

    On the circle of radius :math:`\xi` with :math:`N` evenly spaced points,
    neighbours are :math:`2\xi\sin(\pi/N)` apart (:math:`N \ge 2`); that must exceed
    :math:`d`. The circle is centred on the virtual target
    :math:`r_{vobj} = r_{obj} + R(\theta_{obj}) r_d`, so its points are at least
    :math:`\xi - |R(\theta) r_d| = \xi - |r_d|` from the target, which must exceed
    :math:`d_0`. An obstacle (centre :math:`c`, radius :math:`\rho_o`) crosses the
    circle if some circle point is within :math:`\rho_o + \mu` of :math:`c`:
    :math:`|\,\|c - r_{vobj}\| - \xi\,| < \rho_o + \mu`.

    The pair share is not invariant to a common translation: two neighbours
    :math:`s` apart both moving at velocity :math:`c` satisfy vehicle i's half
    :math:`2 \Delta^T c \ge -\tfrac{\gamma}{2}(s^2 - d^2)` in every direction only if
    :math:`|c| \le \gamma (s^2 - d^2) / (4 s)`; above that speed the filter acts on a
    formation at rest relative to the target. (The target half-plane is invariant:
    a vehicle moving with the target satisfies it with slack :math:`\gamma h_{i0}`.)

    Parameters
    ----------
    radius : float
        :math:`\xi`, m.
    n : float
        Number of vehicles (evenly spaced); a fractional number stands for a smallest
        angular gap of :math:`2\pi / n`.
    distance, target_distance : float
        :math:`d` and :math:`d_0`, m.
    offset : pair of float
        :math:`r_d`, m.
    obstacles : numpy.ndarray, shape (K, 3), optional
        Rows ``[cx, cy, radius]``, m.
    centers : numpy.ndarray, shape (2,) or (M, 2), optional
        Virtual-target positions to test the obstacles at (e.g. samples of its path),
        m; default the origin.
    margin : float, optional
        :math:`\mu`, m; default ``distance / 2`` (:math:`\rho + |r_d|` for the default
        distance).
    speed : float
        Largest speed of the virtual target, m/s, checked against the share limit.
    gamma : float
        Barrier gain (:math:`\kappa / T_s` in the sampled form), 1/s; ``inf`` skips
        the share check.
    form : SampledForm, optional
        The sampled form (:func:`sampled_form`): the circle is checked against the
        distances the sampled filter uses, the tightened :math:`d_2` of a pair and of
        the target, each obstacle's :math:`\rho_o + \mu` tightened by
        :math:`\varepsilon`, and its :math:`\gamma = 1 / T_s` (``gamma`` is then
        ignored). Without it, the continuous form's ``distance`` and ``target_distance``.

    Returns
    -------
    dict
        ``form`` (``"continuous"`` or ``"sampled"``), ``distance`` and
        ``target_distance`` (those checked, m), ``feasible`` (bool),
        ``neighbour_spacing`` (:math:`2\xi\sin(\pi/N)`, m; ``inf`` for one vehicle),
        ``share_speed`` (:math:`\gamma (s^2 - d^2)/(4 s)`, m/s; ``inf`` for one
        vehicle or ``gamma = inf``), ``target_clearance`` (:math:`\xi - |r_d|`, m),
        ``obstacles`` (list of ``(obstacle, center, gap)`` for the crossings, gap in m,
        negative), ``reasons`` (list of one-line strings, empty if feasible).
    """
    norm = math.hypot(float(offset[0]), float(offset[1]))
    spacing = 2.0 * radius * math.sin(math.pi / n) if n >= 2 else math.inf
    clearance = radius - norm
    mu = 0.5 * distance if margin is None else margin
    which = "the distance"
    if form is not None:
        distance, target_distance, gamma = form.distance, form.target_distance, form.gamma
        which = "the sampled form's distance d_2"
    reasons: list[str] = []
    if spacing <= distance:
        reasons.append(
            f"neighbours on the circle are 2 xi sin(pi/N) = 2 ({radius:g}) sin(pi/{n}) = "
            f"{spacing:g} m apart, expected more than {which} {distance:g} m"
        )
    share = math.inf
    if math.isfinite(spacing) and math.isfinite(gamma) and spacing > distance:
        share = gamma * (spacing * spacing - distance * distance) / (4.0 * spacing)
        if speed > share:
            reasons.append(
                f"moving at {speed:g} m/s, neighbours {spacing:g} m apart violate their "
                f"shares of the pair condition above gamma (s^2 - d^2) / (4 s) = {share:g} m/s"
            )
    if clearance <= target_distance:
        reasons.append(
            f"the circle (about the virtual target) comes xi - |offset| = {radius:g} - "
            f"{norm:g} = {clearance:g} m from the target, expected more than the target "
            f"distance {target_distance:g} m"
            + (" (the sampled form's d_2)" if form is not None else "")
        )
    crossings: list[tuple[int, int, float]] = []
    if obstacles is not None and len(obstacles):
        obs = np.asarray(obstacles, dtype=float).reshape(-1, 3)
        ctr = np.zeros((1, 2)) if centers is None else np.asarray(centers, float).reshape(-1, 2)
        for o, (ox, oy, orad) in enumerate(obs):
            keep = orad + mu
            if form is not None:
                keep = sampled_distances(keep, form.deviation, 1.0)[1]
            for c, (px, py) in enumerate(ctr):
                gap = abs(math.hypot(ox - px, oy - py) - radius) - keep
                if gap < 0.0:
                    crossings.append((o, c, gap))
                    reasons.append(
                        f"obstacle {o} (centre ({ox:g}, {oy:g}), radius {orad:g} m, kept "
                        f"{keep:g} m from its centre) crosses the circle about ({px:g}, "
                        f"{py:g}) by {-gap:g} m"
                    )
                    break
    return {
        "form": "continuous" if form is None else "sampled",
        "distance": distance,
        "target_distance": target_distance,
        "feasible": not reasons,
        "neighbour_spacing": spacing,
        "share_speed": share,
        "target_clearance": clearance,
        "obstacles": crossings,
        "reasons": reasons,
    }


def check_formation(radius: float, *args: Any, path: str = "formation.radius", **kw: Any) -> None:
    """Raise :class:`~encircle.errors.ScenarioError` if :func:`formation_feasibility` fails.

    The arguments are those of :func:`formation_feasibility`, plus ``path``, the key
    the message names (with the radius and every reason, ``; ``-joined).
    """
    report = formation_feasibility(radius, *args, **kw)
    if not report["feasible"]:
        reasons = report["reasons"]
        assert isinstance(reasons, list)
        raise ScenarioError(
            path,
            f"got {radius!r}, expected a circle that satisfies the safety constraints: "
            + "; ".join(reasons),
        )


# ------------------------------------------------------------------ deadlock
def detect_deadlock(
    speed: np.ndarray, error: np.ndarray, *, speed_tol: float, error_tol: float
) -> np.ndarray:
    r"""Vehicles stalled away from their goal throughout a window.

    A symmetric configuration can balance the barrier constraints against the
    nominal input so that the filtered input vanishes while the enclosing error
    does not (a KKT point of the filter that is not the goal). Vehicle i is reported
    when, at every sample of the window,

    .. math:: \|u_i\| \le s_{tol} \quad\text{and}\quad \|e_i\| \ge e_{tol}.

    For a moving target pass the speed relative to the goal's motion,
    :math:`\|u_i - \dot r_{vobj}\|`, since a vehicle in formation moves with it.
    Choose the window longer than the slowest transient (a few :math:`1/k`).

    Parameters
    ----------
    speed : numpy.ndarray, shape (W, N)
        :math:`\|u_i\|` over the window, m/s.
    error : numpy.ndarray, shape (W, N)
        Enclosing error norms over the window, m.
    speed_tol, error_tol : float
        Thresholds, m/s and m.

    Returns
    -------
    numpy.ndarray of bool, shape (N,)
        True for the deadlocked vehicles (all False for an empty window).
    """
    s = np.asarray(speed, dtype=float)
    e = np.asarray(error, dtype=float)
    if s.shape != e.shape or s.ndim != 2:
        raise ValueError(f"speed, error: got shapes {s.shape}, {e.shape}, expected equal (W, N)")
    if s.shape[0] == 0:
        return np.zeros(s.shape[1], dtype=bool)
    result: np.ndarray = np.all(s <= speed_tol, axis=0) & np.all(e >= error_tol, axis=0)
    return result
