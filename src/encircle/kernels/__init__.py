r"""Compiled (Numba) step kernels of the closed loop; private, imported on the first run.

:mod:`encircle.simulate` builds the inputs (:mod:`.build`) and calls one of two
drivers, which compute the same numbers:

* :func:`.trials.run_trials`: parallel across trials (small teams, Monte Carlo);
* :func:`.vehicles.run_vehicles`: parallel across blocks of vehicles within each
  phase (large teams).

Both take the run's :class:`~.structures.Features` (:func:`.build.features`): a flag
for each group of phases, True or None, so that a run compiles only the phases it
uses (each combination is one signature, compiled once and cached).

Modules
-------
:mod:`.structures`
    The constants (:class:`~.structures.Model` and its groups), the time-dependent
    inputs (:class:`~.structures.Timeline`), the outputs
    (:class:`~.structures.Outputs`) and the row layouts of every array.
:mod:`.phases`
    The per-vehicle phases, shared by both schedules.
:mod:`.barrier`
    The safety filter of the inputs and the body metrics (:mod:`encircle.safety`),
    shared by both schedules.
:mod:`.teams`
    The phases of a changing team (:mod:`encircle.teams`): the law's weights from the
    epoch and the drawn link states, the held values of sampled mode, the law and its
    solves on the links that are up; entered only when the team changes.
:mod:`.iterative`
    Exact mode's iterative solve of M U = q (GMRES with symmetric Gauss-Seidel, warm-started), for
    large teams whose graph has cycles, its tolerance and its failure message.
:mod:`.rk4`
    The Butcher tableau of classical RK4, its stage update and its combination.
:mod:`.trials`, :mod:`.vehicles`
    The two schedules.
:mod:`.build`
    The kernels' inputs from a :class:`~encircle.plan.Plan`.

The phases and the paper
------------------------
One command (the controller at one instant) is these phases in order; each reads
only what the phases before it wrote (for the in-neighbours too):

=============================  ==============================================================
phase (:mod:`.phases`)          computes
=============================  ==============================================================
``virtual_points``              :math:`r_{vv,i} = r_i + \mathrm{Rot}(\theta_i) r_d` (6),
                                cos and sin of the heading (``headings``: :mod:`.trig`,
                                or turned by the RK4 stage's or step's increment)
``measure``                     the leaders' held measurements
                                :math:`\tilde r_i = r_{obj}(t_s) + w_i` (32)
``track_samples``               estimated mode, at each new sensor sample: each leader's
                                Kalman update of its target state [p, v, a] and the
                                heading and turn rate from it (:mod:`encircle.tracking`)
``leader_estimates``            the filter derivative
                                :math:`\dot x^c = k_c[(I + \mathcal A)\tilde r -
                                (I + \mathcal D + \mathcal L) x^c]` (35) and the virtual
                                target :math:`r_{vobj}, \dot r_{vobj}` of each leader's
                                estimate (12) (with its own velocity, heading and turn
                                rate in the estimated mode)
``enclosing_positions``         :math:`R_i, \dot R_i` of the circle (16) or of the
                                speed-adaptive formation (25)-(26) through its low-pass
                                states; :math:`\hat r_i = r_{vv,i} - R_i`
``law_rhs``                     :math:`q_i` of :math:`MU = q`, the stacked laws (14)-(15)
                                (docs/paper-notes.md, "The laws (14)-(15)")
``dense_solve``                 exact mode, small teams: :math:`U = M^{-1} q` in closed
                                form, :math:`U = \dot R - (M^{-1} K M)\hat r + (M^{-1}
                                B) c` (:math:`-k\hat r` for a common gain), no
                                :math:`q` and no neighbour sums; on a fixed circle
                                with a common gain ``fixed_circle_inputs`` does it
                                with ``virtual_points``, ``enclosing_positions`` and
                                ``unicycle_inputs`` in one loop after ``headings``
``sparse_solve``,               exact mode, large teams: :math:`U = M^{-1} q` by sparse
``iterative_solve``             triangular factors :math:`P_r M P_c = LU`, or GMRES
                                preconditioned by Gauss-Seidel to the relative residual
                                :data:`.iterative.SOLVE_TOLERANCE` on large cyclic graphs
``sampled_solve``,              sampled mode: :math:`u^k = D^{-1}[q^k + \mathcal A_f u^{k-1}]`
``take_sampled``
``filter_inputs``               with ``[safety] enabled`` (:mod:`.barrier`):
                                :math:`u_i = \arg\min \|u - u_{nom,i}\|^2` over the barrier
                                half-planes of the sensed vehicles, the target, the
                                obstacles and the speed limits (``docs/safety.md``)
``unicycle_inputs``             :math:`[v, \omega] = B_i^{-1} u_i` (10), :math:`B_i` of (8),
                                then the saturation
``speed_statistic``             the drive of the low-pass speed state :math:`\bar s_i` of
                                (25)
=============================  ==============================================================

A changing team (:mod:`.teams`, ``docs/changing-teams.md``) first sets the law's
weights ``team_links`` (:math:`a_{ij}, b_i, \deg_i` of the epoch's graph on the links
up; in exact mode :math:`M_{up}^{-1}` over the reachable vehicles), then runs
``team_measure``/``team_estimates`` (held target views), ``team_positions`` (the
re-spaced circle (16) with :math:`\dot R_i`), ``team_receive`` (held neighbour values,
sampled mode), ``team_law_rhs`` (14)-(15) and ``team_sampled_solve`` or
``team_exact_solve`` in place of the fixed-graph ones, and ``team_stop`` (absent
vehicles hold still) after ``unicycle_inputs``.

and the state evolves by

* ``derivative``: the unicycle (4), the filter (35) and the low-pass states, combined
  by RK4 (:mod:`.rk4`) in exact mode;
* ``arc``: the exact arc of (4) with :math:`v, \omega` held, and ``tick_update``: the
  filter's Euler step (35) and the exact hold of the low-pass states, in sampled mode.

``record`` writes the recorded variables (:data:`encircle.layout.VEHICLE_VARS`) and
``record_estimates`` the leaders' estimates (:data:`encircle.layout.ESTIMATE_VARS`);
``velocity_errors`` the estimates' error (``target_velocity_rmse``);
``objective_errors``, ``accumulate`` and ``team_metrics`` the C1-C3 errors and the
summary metrics (:mod:`encircle.metrics`) on the fly; :mod:`.barrier`'s
``separations``, ``count_infeasible`` and ``deadlocks`` the body and safety metrics,
and ``escape_step`` the deadlock escape's state (once a step, or a tick).

Arrays are indexed ``[trial, row, vehicle]``; the rows are named in :mod:`.structures`.
The runtime (:mod:`encircle.runtime`) has its own per-agent arithmetic of the
sampled law; the NumPy reference of the benchmarks checks these kernels.
"""
