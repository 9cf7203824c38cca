r"""What the kernels receive: the run's constants, its time-dependent inputs, its outputs
and the layout of every array they index.

Shapes use N (vehicles), m (leaders), T (trials of a chunk), n_steps (steps of the
run), S (sensor samples), n_g (rows of the target table), n_rec (recorded
instants) and n_e (ensemble instants).

Why the constants are several flat tuples
    A tuple that enters a Numba parallel loop (the trials' ``prange`` or a sweep
    of the vehicle schedule) is handed to the loop's body field by field, and a
    field that is itself a tuple is refused. So :class:`Law`, :class:`Formation`,
    :class:`Filter` and :class:`Solver` hold only scalars and arrays, and the
    sparse matrices (:class:`Csr`) sit beside them in :class:`Model`; a parallel
    loop receives the groups it needs one by one, never the :class:`Model`.

Layouts
    The state channels and the record rows are derived from :mod:`encircle.layout`
    (module-level ints, which Numba compiles in as constants); the kernels' cache
    is stamped with ``layout.py`` too (:data:`._jit.SOURCE_STAMP`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..graph import Csr
from ..layout import ANGLE, CHANNELS, ESTIMATE_VARS, SPEED, STATE_CHANNELS, VEHICLE_VARS
from ..safety import SafetyConstants

__all__ = [
    "BLOCK",
    "DIVERGENCE_LIMIT",
    "NL",
    "NW",
    "Features",
    "Filter",
    "Formation",
    "Law",
    "Model",
    "Outputs",
    "Scratch",
    "Solver",
    "Teams",
    "Timeline",
]

#: A pose beyond this many metres from the origin counts as diverged.
DIVERGENCE_LIMIT = 1e8
#: Vehicles per parallel block of the vehicle schedule.
BLOCK = 2048

# ----------------------------------------------------------------- state channels
#: Channels of the state array (N, CHANNELS) of one trial (encircle.layout).
PX = STATE_CHANNELS.index("x")
PY = STATE_CHANNELS.index("y")
TH = STATE_CHANNELS.index("theta")
XCX = STATE_CHANNELS.index("filter_x")
XCY = STATE_CHANNELS.index("filter_y")
ABAR = ANGLE
SBAR = SPEED
NCH = CHANNELS

# ------------------------------------------------------------------- record rows
#: Rows of the record array (T, len(VEHICLE_VARS), n_rec, N) (encircle.layout).
REC_X = VEHICLE_VARS.index("x")
REC_Y = VEHICLE_VARS.index("y")
REC_THETA = VEHICLE_VARS.index("theta")
REC_V = VEHICLE_VARS.index("v")
REC_OMEGA = VEHICLE_VARS.index("omega")
REC_UX = VEHICLE_VARS.index("u_x")
REC_UY = VEHICLE_VARS.index("u_y")
REC_XVV = VEHICLE_VARS.index("x_vv")
REC_YVV = VEHICLE_VARS.index("y_vv")
REC_RX = VEHICLE_VARS.index("R_x")
REC_RY = VEHICLE_VARS.index("R_y")
REC_MEAS_X = VEHICLE_VARS.index("meas_x")
REC_MEAS_Y = VEHICLE_VARS.index("meas_y")
REC_FILTER_X = VEHICLE_VARS.index("filter_x")
REC_FILTER_Y = VEHICLE_VARS.index("filter_y")

# ------------------------------------------------------------- vehicle work rows
# The vehicle work array w (NW, N) of one trial is a stack of named groups, each a run
# of rows and each row one meaning (VEHICLE_GROUPS; docs/architecture.md, "The kernel's
# data flow"). Every phase's docstring names the groups it reads and writes
# (kernels/phases.py; tests/test_kernels.py checks the claims on poisoned arrays).
#: heading: cos and sin of the heading; at an exact step, the cos and sin of its start,
#: the heading increment a dt omega of the stage state from it, and the increment of the
#: last step (kernels/trig.py, kernels/rk4.py)
C, S, C0, S0, DTH, DSTEP = range(6)
#: command: virtual point r_vv (6); enclosing position R (16)/(25)-(26), its rate R',
#: r_hat = r_vv - R; drive of Theta_bar; unicycle inputs v, omega (10); drive of s_bar (25)
VVX, VVY, RX, RY, RDX, RDY, RHX, RHY, DANG, V, OM, DSPD = range(6, 18)
#: law: right-hand side q of M U = q; input u; the sampled input u^k before it replaces
#: u^(k-1); the sparse solve's vectors (P_r q, then its substitutions)
QX, QY, UX, UY, UNX, UNY, SVX, SVY = range(18, 26)
#: metrics: the C1 error, the bearing phi_i, the C3 error and the C2 error
E1, PHI, E3, E2 = range(26, 30)
#: safety: the filter's status of the vehicle's last solve (encircle.safety.UNCHANGED ...),
#: the nominal input before it (and before a deadlock escape), the escape state (1 while
#: escaping) and the consecutive stalls (encircle.safety.escape_update)
SST, NOMX, NOMY, ESC, STL = range(30, 35)
NW = 35
#: The groups of w: name -> (first row, end row).
VEHICLE_GROUPS = {
    "heading": (C, DSTEP + 1),
    "command": (VVX, DSPD + 1),
    "law": (QX, SVY + 1),
    "metrics": (E1, E2 + 1),
    "safety": (SST, STL + 1),
}

#: How a command finds cos and sin of the headings (:func:`.phases.heading`): by sincos
#: (sampled mode); an exact step's first stage by sincos (every ANCHOR_STEPS-th step) or
#: by turning the last step's by its increment, kept for the later stages; those by
#: turning the step's by the stage's increment.
HEAD_PLAIN, HEAD_ANCHOR, HEAD_FIRST, HEAD_TURN = range(4)
#: An exact step whose index is a multiple of this takes its headings' cos and sin from
#: sincos, which bounds the rounding the turns of the steps between accumulate.
ANCHOR_STEPS = 16

# -------------------------------------------------------------- leader work rows
# The leader work array lw (NL, m) of one trial, in named groups as w:
#: filter: filter derivative (35); virtual-target estimate r_vobj, its rate (12);
#: measurement (32); the measurement term (G r_tilde)_p of (35), the same at every stage
#: of a step; the leader's term c_p = r_vobj,p' + k_i r_vobj,p of the dense solve
DFX, DFY, ROX, ROY, VOX, VOY, MX, MY, GMX, GMY, CX, CY = range(12)
#: tracking: the leader's Kalman state [p, v, a] of the target (encircle.tracking),
#: persisting between steps; the heading, turn rate and offset Rot(theta) r_d from it
EPX, EPY, EVX, EVY, EAX, EAY, ETH, EOM, EOX, EOY = range(12, 22)
NL = 22
#: The groups of lw: name -> (first row, end row).
LEADER_GROUPS = {"filter": (DFX, CY + 1), "tracking": (EPX, EOY + 1)}

#: Rows of the estimate record (T, len(ESTIMATE_VARS), n_rec, m) (encircle.layout).
EREC_VX = ESTIMATE_VARS.index("est_vx")
EREC_VY = ESTIMATE_VARS.index("est_vy")
EREC_TH = ESTIMATE_VARS.index("est_theta")
EREC_OM = ESTIMATE_VARS.index("est_omega")

# ----------------------------------------------------------------- target tables
#: Columns of the target table tgt (n_g, 10): position, velocity, heading, turn rate,
#: cos and sin of the heading, and the offset Rot(theta_obj) r_d of the virtual
#: target (12) (computed once per instant: the same for every leader and trial).
TRX, TRY, TVX, TVY, TTH, TOM, TCS, TSN, TOX, TOY = range(10)
NTGT = 10
#: Columns of the re-spaced circle Timeline.respace (n_g, N, 4): R_i x, y and R_i' x, y
#: of vehicle i at the instant of the row (the re-spaced circle (16) of a changing team).
RPX, RPY, RDPX, RDPY = range(4)
RESPACE = 4
#: Columns of the truth table (n_steps + 1, 5): true target position, true virtual
#: target (12), target heading, at every step (the metrics' reference).
GRX, GRY, GVX, GVY, GTH = range(5)
NTRUTH = 5


# ---------------------------------------------------------------- the constants
class Law(NamedTuple):
    """The vehicles and the enclosing law (10), (14)-(15): per-vehicle constants."""

    alpha: float  # r_d = [alpha, beta], m (alpha != 0)
    beta: float
    vmax: float  # |v| limit, m/s (inf when unbounded)
    omax: float  # |omega| limit, rad/s (inf when unbounded)
    gains: np.ndarray  # (N,) k_i, 1/s
    b: np.ndarray  # (N,) leader mask b_i as floats
    deg: np.ndarray  # (N,) deg_i, in-degree including the target edge
    vdeg: np.ndarray  # (N,) in-degree among vehicles
    lead: np.ndarray  # (m,) int64: vehicle index of leader p
    lpos: np.ndarray  # (N,) int64: leader position p of vehicle i, or -1


class Formation(NamedTuple):
    """The enclosing positions: the fixed circle (16) or the speed-adaptive one (25)-(26)."""

    radius: float  # xi, m
    k_r: float  # speed sensitivity of (25), s/m
    tau: float  # time constant of the low-pass states Theta_bar, s_bar, s
    adaptive: int  # 1: (25)-(26), 0: (16)
    heading_sum: int  # psi_i is the sum of the neighbours' headings (literal (26))
    heading_ref: int  # psi_i from the neighbours' reference headings
    speed_sum: int  # s_i is the sum of the neighbours' speeds (literal (25))
    speed_ref: int  # s_i from the neighbours' speed states s_bar_j
    rate_filtered: int  # R' is the low-pass state's derivative (else R' = 0)
    angles: np.ndarray  # (N,) assigned angles a_i, rad
    spacing: np.ndarray  # (N,) a_{i+1} - a_i (vehicle N+1 is vehicle 1), rad
    succ: np.ndarray  # (N,) int64: vehicle i+1 (N+1 is 1), the next round the circle (C2)
    rfx: np.ndarray  # (N,) positions (16), m
    rfy: np.ndarray


class Filter(NamedTuple):
    """The leaders' consensus filter (34)-(35) and their sensor (32); its matrices are
    :attr:`Model.F` and :attr:`Model.G`."""

    kc: float  # k_c, 1/s
    on: int  # the leaders run the filter
    vel_filter: int  # the leaders take r_obj' from the filter derivative (else measured)
    noisy: int  # the measurements carry noise
    est: int  # the leaders use their Kalman estimates of r_obj', theta_obj, theta_obj'
    sens_period: float  # sensor period T of the Kalman filter's prediction, s


class Solver(NamedTuple):
    """The exact solve of M U = q; the sparse factors are :attr:`Model.L` and :attr:`Model.U`.

    Three kinds: dense (``dense``: the closed form of M^-1 q, :func:`.phases.dense_solve`),
    the exact sparse factors (neither flag), or the
    iterative solve (``iterative``, :mod:`.iterative`): GMRES on M in the solve's
    numbering (``perm_r``), preconditioned by symmetric Gauss-Seidel on that M.
    """

    dense: int  # 1: U in closed form (common, mkm, lead_w); 0: P_r M P_c = L U, substitution
    common: int  # 1: every vehicle has the same gain (M^-1 K M = k I)
    k: float  # the common gain, 1/s (0 when the gains differ)
    mkm: np.ndarray  # (N, N) M^-1 K M when the gains differ, or (0, 0)
    lead_w: np.ndarray  # (N, m) M^-1 B on the leaders' columns: b_j (M^-1)_ij, j = lead[p]
    perm_r: np.ndarray  # (N,) int64 row permutation: (P_r q)[perm_r[i]] = q[i]
    perm_c: np.ndarray  # (N,) int64 column permutation: x[i] = z[perm_c[i]]
    iterative: int  # 1: GMRES (perm_r = perm_c: vehicle i at position perm_r[i])
    tol: float  # relative residual ||q - M U||_2 / ||q||_2 at which the iteration stops
    restart: int  # GMRES restart length m
    maxit: int  # iterations of one solve after which it has failed
    predict: int  # 1: start each RK4 stage from the earlier stages' extrapolation
    mptr: np.ndarray  # (N + 1,) int64: M in the solve's numbering, by compressed rows
    midx: np.ndarray  # (nnz,) int64
    mdat: np.ndarray  # (nnz,) float64
    mdiag: np.ndarray  # (N,) int64 position of row i's diagonal entry in midx, mdat
    dinv: np.ndarray  # (N,) 1 / M_ii, or (1,)


class Teams(NamedTuple):
    """A changing team (:mod:`encircle.teams`, :mod:`.teams`): epochs, link draws, re-spacing.

    Links are numbered as :func:`encircle.plan.link_count` defines: the E entries of
    :attr:`Model.adj` (the union of the run's graphs) in CSR order, then the N target
    links (link E + i: vehicle i's view of the target). With ``respace``, the re-spaced
    circle is :attr:`Timeline.respace`.
    """

    on: int  # the team changes (every field below is read only then)
    links: int  # link failures are drawn (else every link is up)
    respace: int  # the enclosing positions come from Timeline.respace
    stale: int  # sampled mode: ticks a held value is used after its last reception
    epoch: np.ndarray  # (n_steps + 1,) int64: epoch in force at step k
    emask: np.ndarray  # (n_ep, E) int8: entry e of adj is an edge of the epoch's graph
    tmask: np.ndarray  # (n_ep, N) int8: vehicle i sees the target in the epoch's graph
    present: np.ndarray  # (n_ep, N) int8: vehicle i is present in the epoch


class Scratch(NamedTuple):
    """Preallocated per-trial scratch of the safety phases, of a changing team, of the
    iterative solve and of the vehicle schedule's sampled law.

    The safety fields are never read back; the team's (``up`` ... ``here``) carry a
    trial's link state from tick to tick (zero-size unless :attr:`Teams.on`); ``pk`` is
    zero-size except for a sampled run on the vehicle schedule.
    """

    a: np.ndarray  # (T, N, m_max, 2) half-plane normals of each vehicle's QP
    b: np.ndarray  # (T, N, m_max) their offsets
    cx: np.ndarray  # (T, N) int64 cell coordinates of each point
    cy: np.ndarray  # (T, N) int64
    start: np.ndarray  # (T, H + 1) int64 first point of each hash bucket (counting sort)
    fill: np.ndarray  # (T, H) int64 counting-sort cursor
    order: np.ndarray  # (T, N) int64 points sorted by bucket
    up: np.ndarray  # (T, n_li, E + N) int8 link drawn up at link instant j (ticks or steps)
    wt: np.ndarray  # (T, E) a_ij of entry e in the law now (0 or 1)
    bt: np.ndarray  # (T, N) b_i in the law now
    vd: np.ndarray  # (T, N) in-degree among vehicles in the law now
    dg: np.ndarray  # (T, N) deg_i = vd_i + b_i
    age: np.ndarray  # (T, E + N) int64 ticks since link l last delivered (sampled mode)
    hold: np.ndarray  # (T, 4, E) r_hat_j x, y and u_j x, y last delivered over entry e
    lhold: np.ndarray  # (T, 6, m) leader p's last measurement, r_vobj and r_vobj' estimates
    minv: np.ndarray  # (T, N, N) exact mode: inverse of the law's M on the up sub-graph
    lu: np.ndarray  # (T, N, N) exact mode: the elimination's work matrix
    pat: np.ndarray  # (T, E + N) int8 the weights M was last built for (-1: never)
    reach: np.ndarray  # (T, N) int8 exact mode: reached from the target on the up sub-graph
    here: np.ndarray  # (T, N) int8 vehicle i is present now
    kv: np.ndarray  # (T, m + 6, N) complex128 the iterative solve's vectors (.iterative)
    kh: np.ndarray  # (T, m + 1, m + 3) complex128 its Hessenberg matrix and rotations
    kst: np.ndarray  # (T, NKST) its status (.iterative.KST_*)
    pk: np.ndarray  # (T, N or 0, PACK) the vehicle schedule's packed neighbour values (PK_*)


#: Columns of :attr:`Scratch.pk`: vehicle j's r_hat_j and u_j^(k-1) side by side, so that
#: the sampled law's sums over in-neighbours read one cache line per link, not four rows.
PK_RHX, PK_RHY, PK_UX, PK_UY = range(4)
PACK = 4


class Model(NamedTuple):
    """Constants of a run (one compiled type for every scenario)."""

    law: Law
    adj: Csr  # (N, N) A_f: row i lists i's in-neighbours (a_ij = 1; dat unused)
    formation: Formation
    filter: Filter
    F: Csr  # (m, m) I + D + L of the leader subgraph (35)
    G: Csr  # (m, m) I + A of the leader subgraph (35)
    solver: Solver
    L: Csr  # (N, N) unit-lower factor of P_r M P_c, or empty (dense, iterative, sampled)
    U: Csr  # (N, N) upper factor, or empty
    safety: SafetyConstants
    teams: Teams


class Timeline(NamedTuple):
    """Time-dependent inputs sampled on the run's grids."""

    exact: int  # 1: RK4 (exact mode); 0: sampled controller with exact arcs
    dt: float  # step, s
    period: float  # controller tick sub * dt (sampled mode), s
    sub: int  # steps per tick (sampled mode)
    lp_gain: float  # per-tick gain of the exact zero-order hold of the low-pass states, s
    n_steps: int
    tgt: np.ndarray  # (n_g, 10) target table: half-step grid (exact, n_g = 2 n_steps + 1)
    #                  or step grid (sampled, n_g = n_steps + 1)
    respace: np.ndarray  # (n_g, N, RESPACE) the re-spaced circle on the target table's
    #                      grid (Teams.respace), or (n_g, 0, RESPACE)
    sample_r: np.ndarray  # (S, 2) target position at the sensor instants
    midx: np.ndarray  # (n_steps + 1,) int64: sensor sample held at each step
    truth: np.ndarray  # (n_steps + 1, 5) truth table
    tail: np.ndarray  # (n_steps + 1,) int8: step in the final metric window
    half: np.ndarray  # (n_steps + 1,) int8: step in the filter-RMSE window
    est_gain: np.ndarray  # (S, 6, 2) Kalman gains K_s (encircle.tracking), or (0, 6, 2)
    est_vvar: np.ndarray  # (S,) tr P_vv of sample s, m^2/s^2, or (0,)


class Outputs(NamedTuple):
    """What the drivers write, and how (the arrays of one chunk of T trials)."""

    rec: np.ndarray  # (T, len(VEHICLE_VARS), n_rec, N) records; n_rec = 0: none
    every: int  # record every `every`-th step
    metrics: int  # accumulate the summary metrics
    settle: float  # |C1| threshold of the settling time, m
    acc: np.ndarray  # (T, 3, N) sums of |C1|, |C2|, |C3| over the final window
    lastbad: np.ndarray  # (T,) int64: last step with some |C1| > settle, -1 if none
    fsq: np.ndarray  # (T,) sum of squared filter errors over the filter-RMSE window
    ens: np.ndarray  # (T, 3, n_e) worst vehicle's |C1|, |C2|, |C3| every ens_every-th step
    ens_every: int
    fail: np.ndarray  # (T, 2) int64: first step with a bad state (or -1) and the vehicle
    sep: np.ndarray  # (T,) smallest squared distance between two body centres so far, m^2
    tdist: np.ndarray  # (T,) smallest squared distance of a body centre to the target, m^2
    hits: np.ndarray  # (T, H) int64 open-addressing set of overlapping pairs i N + j, -1 free
    ncoll: np.ndarray  # (T,) int64 distinct pairs whose bodies overlapped
    infeas: np.ndarray  # (T,) int64 infeasible solves of the filter (commands at the steps)
    stall: np.ndarray  # (T, N) int64 consecutive steps each vehicle has stalled
    dead: np.ndarray  # (T,) int64 vehicles that stalled for stall_steps steps at some time
    erec: np.ndarray  # (T, len(ESTIMATE_VARS), n_rec, m) leaders' estimates; (T, 4, 0, m): none
    vsq: np.ndarray  # (T,) sum of squared velocity-estimate errors over the filter-RMSE window


class Features(NamedTuple):
    """What a run uses besides its mode (``Timeline.exact``, which chooses the kernel), a
    flag a group (of alternatives, each its own flag): True, or None where the run does
    not use it.

    The kernels take them as their last arguments, in this order
    (:func:`.trials.steps_exact`): an argument that is None has Numba's none type, and
    Numba's dead-branch pruning removes the code under ``if flag is not None:`` before it
    types the function, so a run compiles only the groups it uses. Each combination is
    one signature, compiled once and cached.
    """

    safe: bool | None  # the safety filter (SafetyConstants.on)
    bodies: bool | None  # the body metrics (SafetyConstants.bodies, with the summary metrics)
    team: bool | None  # a changing team (Teams.on)
    fixed: bool | None  # a fixed team (the law on Model.adj)
    dense: bool | None  # exact mode, fixed team: U = M^-1 q in closed form (Solver.lead_w)
    circle: bool | None  # ... of a fixed circle with a common gain: the one-loop command
    sparse: bool | None  # ... the sparse triangular factors (Model.L, Model.U)
    gmres: bool | None  # ... the iterative solve (Solver.iterative)
    est: bool | None  # the leaders' Kalman estimates (Filter.est)
    record: bool | None  # the record (Outputs.rec has instants)
    metrics: bool | None  # the summary metrics on the fly (Outputs.metrics)
