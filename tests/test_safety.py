"""The safety filter: half-planes, the exact 2-D QP, the sampled bound, the cell list."""

from __future__ import annotations

import math

import numba
import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, nnls

from encircle import safety
from encircle.errors import ScenarioError
from encircle.vehicles import arc_step, inverse_input, saturate, virtual_point

seeds = st.integers(0, 2**32 - 1)


def random_problem(rng: np.random.Generator, feasible: bool) -> tuple[np.ndarray, ...]:
    """A handful of half-planes with unit-scale normals; feasible ones contain a known point."""
    m = int(rng.integers(1, 9))
    a = rng.normal(size=(m, 2))
    if feasible:
        inside = rng.normal(size=2)
        b = a @ inside - rng.exponential(0.5, size=m)
    else:
        b = rng.normal(size=m)
    u_nom = 2.0 * rng.normal(size=2)
    return u_nom, a, b, m


def osqp_solve(u_nom: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, str]:
    prob = osqp.OSQP()
    prob.setup(
        P=sp.csc_matrix(2.0 * np.eye(2)),
        q=-2.0 * u_nom,
        A=sp.csc_matrix(a),
        l=b,
        u=np.full(len(b), np.inf),
        verbose=False,
        eps_abs=1e-10,
        eps_rel=1e-10,
        polishing=True,
        max_iter=200_000,
    )
    res = prob.solve(raise_error=False)
    return np.asarray(res.x), str(res.info.status)


def kkt_residual(u_nom: np.ndarray, a: np.ndarray, b: np.ndarray, u: np.ndarray) -> float:
    """Optimality certificate: u - u_nom = sum of lambda_k a_k, lambda >= 0, over the active set."""
    scale = 1.0 + np.abs(b) + np.abs(a @ u)
    active = (a @ u - b) <= 1e-9 * scale
    if not active.any():
        return float(np.linalg.norm(u - u_nom))
    _, residual = nnls(a[active].T, u - u_nom)
    return float(residual) / (1.0 + float(np.linalg.norm(u_nom)))


def violation(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> float:
    """Largest violation of a u >= b relative to the size of the terms."""
    scale = 1.0 + np.abs(b) + np.abs(a @ u) + np.abs(a).sum(axis=1) * np.abs(u).max()
    return float(np.max((b - a @ u) / scale, initial=-np.inf))


# ------------------------------------------------------------------ half-planes
@given(seeds)
def test_pair_halves_add_up_to_the_pair_condition(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pi, pj, ui, uj = rng.normal(size=(4, 2))
    d, gamma = rng.uniform(0.1, 2.0), rng.uniform(0.1, 5.0)
    ai0, ai1, bi = safety.pair_halfplane(*pi, *pj, d, gamma)
    aj0, aj1, bj = safety.pair_halfplane(*pj, *pi, d, gamma)
    h = float(np.sum((pi - pj) ** 2) - d * d)
    hdot = 2.0 * float((pi - pj) @ (ui - uj))
    # (share of i) + (share of j) is exactly hdot + gamma h >= 0.
    total = (ai0 * ui[0] + ai1 * ui[1] - bi) + (aj0 * uj[0] + aj1 * uj[1] - bj)
    assert total == pytest.approx(hdot + gamma * h, rel=1e-12, abs=1e-12)
    assert bi == bj


def test_target_and_obstacle_halfplanes_are_the_barrier_conditions() -> None:
    p, r, rdot, u = np.array([1.0, 2.0]), np.array([0.5, -1.0]), np.array([0.3, 0.1]), np.ones(2)
    ax, ay, b = safety.target_halfplane(*p, *r, *rdot, 1.5, 2.0)
    h = float(np.sum((p - r) ** 2) - 1.5**2)
    assert ax * u[0] + ay * u[1] - b == pytest.approx(2 * (p - r) @ (u - rdot) + 2.0 * h)
    ax, ay, b = safety.obstacle_halfplane(*p, *r, 0.7, 0.3, 2.0)
    assert (ax, ay) == (1.0, 6.0)
    assert b == pytest.approx(-2.0 * (np.sum((p - r) ** 2) - 1.0))


@given(seeds)
def test_speed_halfplanes_bound_v_and_omega(seed: int) -> None:
    rng = np.random.default_rng(seed)
    theta, alpha, beta = (
        rng.uniform(-4, 4),
        rng.choice([-1, 1]) * rng.uniform(0.05, 1),
        rng.normal(),
    )
    v_max, omega_max = rng.uniform(0.1, 2), rng.uniform(0.1, 3)
    a, b = np.zeros((4, 2)), np.zeros(4)
    assert safety.speed_halfplanes(theta, alpha, beta, v_max, omega_max, a, b, 0) == 4
    ux, uy, status = safety.solve_qp2(10 * rng.normal(size=2), a, b, 4)
    assert status != safety.INFEASIBLE  # u = 0 satisfies all four
    v, omega = inverse_input(np.array([ux, uy]), np.float64(theta), alpha, beta)
    assert abs(v) <= v_max * (1 + 1e-9) and abs(omega) <= omega_max * (1 + 1e-9)
    assert safety.speed_halfplanes(theta, alpha, beta, math.inf, math.inf, a, b, 0) == 0


@given(seeds, st.floats(0.0, 1.0))
def test_constraints_with_nonpositive_b_survive_saturation(seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    u_nom, a, b, m = random_problem(rng, feasible=True)
    ux, uy, _ = safety.solve_qp2(u_nom, a, b, m)
    u = np.array([ux, uy])
    kept = b <= 0
    assert violation(a[kept], b[kept], scale * u) <= 1e-9


def solve_random_problem(
    seed: int, *, feasible: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """A random problem (:func:`random_problem`) and what :func:`solve_qp2` makes of it."""
    u_nom, a, b, m = random_problem(np.random.default_rng(seed), feasible=feasible)
    ux, uy, status = safety.solve_qp2(u_nom, a, b, m)
    return u_nom, a, b, np.array([ux, uy]), status


# ------------------------------------------------------------------ the QP
@given(seeds)
def test_qp2_is_the_exact_minimiser(seed: int) -> None:
    u_nom, a, b, u, status = solve_random_problem(seed, feasible=True)
    assert status in (safety.UNCHANGED, safety.CONSTRAINED)
    assert violation(a, b, u) <= 1e-9
    assert kkt_residual(u_nom, a, b, u) <= 1e-9
    ref, ref_status = osqp_solve(u_nom, a, b)
    # OSQP at 1e-10 now and then stops at its iteration limit on a sharp vertex; the
    # KKT certificate above does not depend on it.
    if ref_status == "solved":
        assert np.allclose(u, ref, atol=1e-6 * (1 + np.abs(u_nom).max()))
        assert np.sum((u - u_nom) ** 2) <= np.sum((ref - u_nom) ** 2) + 1e-8


@given(seeds)
def test_qp2_returns_the_nominal_input_when_no_constraint_is_active(seed: int) -> None:
    rng = np.random.default_rng(seed)
    u_nom, a, _, m = random_problem(rng, feasible=True)
    b = a @ u_nom - rng.exponential(1.0, size=m)
    ux, uy, status = safety.solve_qp2(u_nom, a, b, m)
    assert (ux, uy, status) == (u_nom[0], u_nom[1], safety.UNCHANGED)


@given(seeds)
def test_infeasible_problems_fall_back_to_the_relaxed_set(seed: int) -> None:
    u_nom, a, b, u, status = solve_random_problem(seed, feasible=False)
    # An LP feasibility test, independent of the enumeration.
    lp = linprog(np.zeros(2), A_ub=-a, b_ub=-b, bounds=[(None, None)] * 2, method="highs")
    if status == safety.INFEASIBLE:
        assert lp.status == 2
        b = np.minimum(b, 0.0)
    else:
        assert lp.status == 0
    assert violation(a, b, u) <= 1e-9
    assert kkt_residual(u_nom, a, b, u) <= 1e-9
    ref, ref_status = osqp_solve(u_nom, a, b)
    # The relaxed set can be a thin cone at 0, where OSQP may stop at its iteration limit.
    if ref_status == "solved":
        assert np.allclose(u, ref, atol=1e-6 * (1 + np.abs(u_nom).max()))


def test_infeasible_example_keeps_the_constraints_that_standing_still_keeps() -> None:
    # Squeezed: pushed right by one half-plane, left by another, and a speed-like
    # limit on the y component that u = 0 satisfies.
    a = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0]])
    b = np.array([1.0, 1.0, -0.5])
    ux, uy, status = safety.solve_qp2(np.array([0.3, 2.0]), a, b, 3)
    assert status == safety.INFEASIBLE
    assert (ux, uy) == (0.0, 0.5)


@given(seeds, st.booleans())
def test_compiled_and_plain_qp2_agree_exactly(seed: int, feasible: bool) -> None:
    rng = np.random.default_rng(seed)
    u_nom, a, b, m = random_problem(rng, feasible)
    plain = safety.solve_qp2(u_nom, a, b, m)
    compiled = safety.solve_qp2_compiled(u_nom, a, b, m)
    assert tuple(map(float, plain[:2])) == compiled[:2]
    assert plain[2] == compiled[2]


def test_kernel_building_blocks_compile_unchanged_without_reference_counting() -> None:
    a, b = np.zeros((4, 2)), np.zeros(4)
    cases = [
        (safety.pair_halfplane, (0.1, 0.2, 1.0, -0.5, 0.4, 2.0)),
        (safety.target_halfplane, (0.1, 0.2, 1.0, -0.5, 0.3, 0.1, 0.4, 2.0)),
        (safety.obstacle_halfplane, (0.1, 0.2, 1.0, -0.5, 0.3, 0.2, 2.0)),
        (safety.arc_deviation_bound, (0.5, -1.2, 0.2, 0.2)),
        (safety.team_deviation_bound, (0.5, 1.2, 0.2, 0.2)),
        (safety.sampled_distances, (0.4, 0.05, 0.7)),
    ]
    for func, args in cases:
        compiled = numba.njit(_nrt=False)(func)
        assert compiled(*args) == func(*args)
    compiled = numba.njit(_nrt=False)(safety.speed_halfplanes)
    assert compiled(0.3, 0.2, 0.05, 0.5, 1.0, a, b, 0) == 4
    a2, b2 = np.zeros((4, 2)), np.zeros(4)
    safety.speed_halfplanes(0.3, 0.2, 0.05, 0.5, 1.0, a2, b2, 0)
    assert np.array_equal(a, a2) and np.array_equal(b, b2)


def test_qp2_degenerate_rows() -> None:
    a = np.zeros((3, 2))
    b = np.array([-1.0, 0.0, 0.0])
    assert safety.solve_qp2(np.array([1.0, 2.0]), a, b, 3) == (1.0, 2.0, safety.UNCHANGED)
    b[1] = 1.0  # 0 >= 1 has no solution
    assert safety.solve_qp2_compiled(np.array([1.0, 2.0]), a, b, 3)[2] == safety.INFEASIBLE
    # Two copies of one line, and no constraints at all.
    a = np.array([[1.0, 0.0], [1.0, 0.0]])
    b = np.array([1.0, 1.0])
    assert safety.solve_qp2(np.array([0.0, 2.0]), a, b, 2) == (1.0, 2.0, safety.CONSTRAINED)
    assert safety.solve_qp2(np.array([0.0, 2.0]), a, b, 0) == (0.0, 2.0, safety.UNCHANGED)


# ------------------------------------------------------------------ sampled form
@given(seeds)
def test_arc_deviation_bound_holds_on_random_arcs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    alpha = rng.choice([-1.0, 1.0]) * rng.uniform(0.02, 1.0)
    beta = rng.uniform(-1.0, 1.0)
    v, omega = rng.uniform(-2, 2), rng.choice([0.0, 1.0]) * rng.uniform(-6, 6)
    period = rng.uniform(0.01, 2.0)
    pose = np.array([rng.normal(), rng.normal(), rng.uniform(-4, 4)])
    p0 = virtual_point(pose, alpha, beta)
    # u = B(theta) [v, omega], the virtual point's initial velocity.
    c, s = math.cos(pose[2]), math.sin(pose[2])
    u = np.array([c * v - (alpha * s + beta * c) * omega, s * v + (alpha * c - beta * s) * omega])
    t = np.linspace(0.0, period, 41)
    poses = arc_step(np.broadcast_to(pose, (41, 3)), np.full(41, v), np.full(41, omega), t)  # type: ignore[arg-type]
    dev = np.linalg.norm(virtual_point(poses, alpha, beta) - p0 - t[:, None] * u, axis=1)
    bound = safety.arc_deviation_bound(v, omega, math.hypot(alpha, beta), period)
    assert np.all(dev <= bound * (1 + 1e-9) + 1e-12)
    # Second order and tight for small turns: |delta(T)| ~ |u| |omega| T^2 / 2, and
    # |u| <= |v| + |omega| |r_d| is the only slack of the bound.
    if abs(omega) * period < 0.1:
        assert dev[-1] >= 0.95 * np.linalg.norm(u) * abs(omega) * period**2 / 2


@given(seeds, st.floats(0.05, 1.0))
def test_sampled_pair_form_keeps_the_distance_against_worst_deviations(
    seed: int, kappa: float
) -> None:
    rng = np.random.default_rng(seed)
    d, e, period = rng.uniform(0.2, 2.0), rng.uniform(0.0, 0.3), rng.uniform(0.05, 1.0)
    d1, d2 = safety.sampled_distances(d, e, kappa)
    delta = rng.normal(size=2)
    delta *= rng.uniform(d1, 2 * d2) / np.linalg.norm(delta)
    # The relative input on the boundary of the summed condition, plus any component
    # along the boundary line.
    h2 = float(delta @ delta - d2 * d2)
    n = delta / np.linalg.norm(delta)
    du = -kappa * h2 / (2 * period * np.linalg.norm(delta)) * n
    du += rng.normal() * 3 * np.array([-n[1], n[0]])
    t = np.linspace(0.0, period, 101)
    model = delta + t[:, None] * du
    # Adversarial deviation: everything towards the other point.
    true = np.linalg.norm(model, axis=1) - e
    assert np.all(true >= d - 1e-9)
    assert true[-1] >= d1 - 1e-9


@settings(max_examples=8, deadline=None)
@given(seeds, st.integers(3, 6))
def test_sampled_unicycles_keep_the_distance_at_every_dt_point(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    alpha, beta = 0.2, 0.05
    v_max, omega_max, period, sub = 0.6, 1.5, 0.2, 8
    d = 0.5
    eps = safety.team_deviation_bound(v_max, omega_max, math.hypot(alpha, beta), period)
    d1, d2 = safety.sampled_distances(d, 2 * eps, 1.0)
    sensing = d2 + 2 * period * (v_max + omega_max * math.hypot(alpha, beta)) + 0.1
    pts = []
    while len(pts) < n:
        p = rng.uniform(-2.0, 2.0, size=2)
        if all(np.linalg.norm(p - q) >= d1 for q in pts):
            pts.append(p)
    theta = rng.uniform(-math.pi, math.pi, n)
    c, s = np.cos(theta), np.sin(theta)
    poses = np.column_stack(
        [
            np.array(pts)[:, 0] - alpha * c + beta * s,
            np.array(pts)[:, 1] - alpha * s - beta * c,
            theta,
        ]
    )
    worst = math.inf
    infeasible = 0
    for _ in range(40):
        p = virtual_point(poses, alpha, beta)
        # Nominal: everybody to the centroid, plus a random push.
        u_nom = -1.5 * (p - p.mean(axis=0)) + 0.3 * rng.normal(size=(n, 2))
        u, status = safety.filter_inputs(
            p,
            u_nom,
            distance=d,
            sensing_radius=sensing,
            headings=poses[:, 2],
            offset=(alpha, beta),
            v_max=v_max,
            omega_max=omega_max,
            period=period,
            deviation=eps,
        )
        infeasible += int(np.sum(status == safety.INFEASIBLE))
        v, omega = saturate(*inverse_input(u, poses[:, 2], alpha, beta), v_max, omega_max)
        for _ in range(sub):
            poses = arc_step(poses, v, omega, period / sub)
            q = virtual_point(poses, alpha, beta)
            gaps = np.linalg.norm(q[:, None] - q[None], axis=2) + np.diag(np.full(n, np.inf))
            worst = min(worst, float(gaps.min()))
    assume(infeasible == 0)
    assert worst >= d - 1e-9


# ------------------------------------------------------------------ closed loop, continuous
@settings(max_examples=10, deadline=None)
@given(seeds, st.integers(2, 8))
def test_single_integrators_through_the_filter_never_get_closer_than_d(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    d, gamma, dt = 0.4, 4.0, 2e-3
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(-1.5, 1.5, size=2)
        if all(np.linalg.norm(p - q) >= d for q in pts):
            pts.append(p)
    p = np.array(pts)
    goal = rng.normal(scale=0.3, size=2)
    worst = math.inf
    for _ in range(300):
        # Random nominal inputs that pull the whole team onto one point.
        u_nom = -2.0 * (p - goal) + 0.5 * rng.normal(size=(n, 2))
        u, status = safety.filter_inputs(p, u_nom, distance=d, sensing_radius=2 * d, gamma=gamma)
        assert np.all(status != safety.INFEASIBLE)
        p = p + dt * u
        gaps = np.linalg.norm(p[:, None] - p[None], axis=2) + np.diag(np.full(n, np.inf))
        worst = min(worst, float(gaps.min()))
    # Euler steps keep h >= (1 - gamma dt) h >= 0: the bound d - O(dt) is in fact d.
    assert worst >= d * (1 - 1e-9)


@given(seeds, st.integers(1, 12))
def test_team_filter_satisfies_every_constraint_of_every_vehicle(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-2, 2, size=(n, 2))
    u_nom = rng.normal(scale=2.0, size=(n, 2))
    # Some vehicles escape a deadlock: a different nominal input, the same constraints.
    escaping = rng.random(n) < 0.5
    theta = rng.uniform(-math.pi, math.pi, n)
    target, tvel = rng.uniform(-2, 2, size=2), rng.normal(scale=0.3, size=2)
    obstacles = np.column_stack([rng.uniform(-3, 3, size=(2, 2)), rng.uniform(0.1, 0.5, 2)])
    d, d0, mu, gamma, sensing, alpha, beta = 0.4, 0.5, 0.2, 2.0, 1.0, 0.2, 0.0
    v_max, omega_max = 1.0, 3.0
    u, status = safety.filter_inputs(
        p,
        u_nom,
        distance=d,
        sensing_radius=sensing,
        gamma=gamma,
        target=target,
        target_velocity=tvel,
        target_distance=d0,
        obstacles=obstacles,
        margin=mu,
        headings=theta,
        offset=(alpha, beta),
        v_max=v_max,
        omega_max=omega_max,
        escaping=escaping,
    )
    for i in range(n):
        if escaping[i]:
            u_nom[i] = safety.roundabout_input(*p[i], *target, *tvel, *u_nom[i])
        # The constraints of vehicle i, written out from the barrier functions.
        rows, rhs = [], []
        for j in range(n):
            dp = p[i] - p[j]
            if j != i and dp @ dp <= sensing**2:
                rows.append(2 * dp)
                rhs.append(-0.5 * gamma * (dp @ dp - d * d))
        dp = p[i] - target
        rows.append(2 * dp)
        rhs.append(2 * dp @ tvel - gamma * (dp @ dp - d0 * d0))
        for cx, cy, r in obstacles:
            dp = p[i] - (cx, cy)
            rows.append(2 * dp)
            rhs.append(-gamma * (dp @ dp - (r + mu) ** 2))
        a, b = np.array(rows), np.array(rhs)
        if status[i] == safety.INFEASIBLE:
            b = np.minimum(b, 0.0)
        assert violation(a, b, u[i]) <= 1e-9
        v, omega = inverse_input(u[i], theta[i], alpha, beta)
        assert abs(v) <= v_max * (1 + 1e-9) and abs(omega) <= omega_max * (1 + 1e-9)
        if status[i] == safety.UNCHANGED:
            assert np.array_equal(u[i], u_nom[i])
        elif status[i] == safety.CONSTRAINED:
            v0, omega0 = inverse_input(u_nom[i], theta[i], alpha, beta)
            assert violation(a, b, u_nom[i]) > 0 or abs(v0) > v_max or abs(omega0) > omega_max


def test_filter_leaves_far_apart_vehicles_alone() -> None:
    p = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    u_nom = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    u, status = safety.filter_inputs(
        p,
        u_nom,
        distance=0.5,
        sensing_radius=1.0,
        target=np.array([2.5, 2.5]),
        target_velocity=np.zeros(2),
        target_distance=0.5,
        obstacles=np.array([[10.0, 10.0, 1.0]]),
    )
    assert np.array_equal(u, u_nom)
    assert np.all(status == safety.UNCHANGED)


def test_filter_target_and_obstacle_constraints_hold() -> None:
    p = np.array([[1.0, 0.0], [-1.0, 0.0]])
    u_nom = np.array([[-3.0, 0.0], [3.0, 0.0]])
    target, tvel = np.zeros(2), np.array([0.2, 0.0])
    obstacles = np.array([[0.0, 3.0, 0.5]])
    u, status = safety.filter_inputs(
        p,
        u_nom,
        distance=0.5,
        sensing_radius=3.0,
        target=target,
        target_velocity=tvel,
        target_distance=0.6,
        obstacles=obstacles,
    )
    assert np.all(status == safety.CONSTRAINED)
    for i in range(2):
        ax, ay, b = safety.target_halfplane(*p[i], *target, *tvel, 0.6, 1.0)
        assert ax * u[i, 0] + ay * u[i, 1] >= b - 1e-9


# ------------------------------------------------------------------ cell list
points_sets = st.tuples(seeds, st.integers(0, 120), st.floats(0.05, 3.0), st.booleans())


@given(points_sets)
def test_neighbour_pairs_equal_brute_force(args: tuple[int, int, float, bool]) -> None:
    seed, n, radius, clustered = args
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-5, 5, size=(n, 2))
    if clustered and n:
        # Repeated points and points on a lattice of the radius: the boundary cases.
        pts[: n // 2] = np.round(pts[: n // 2] / radius) * radius
        pts[n // 3 :: 5] = pts[0]
    i, j = safety.neighbour_pairs(pts, radius)
    bi, bj = np.triu_indices(n, k=1)
    dx = pts[bi, 0] - pts[bj, 0]
    dy = pts[bi, 1] - pts[bj, 1]
    keep = dx * dx + dy * dy <= radius * radius
    assert np.array_equal(i, bi[keep]) and np.array_equal(j, bj[keep])
    assert i.dtype == np.int64


def test_neighbour_pairs_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="radius"):
        safety.neighbour_pairs(np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        safety.neighbour_pairs(np.array([[0.0, np.nan]]), 1.0)
    with pytest.raises(ValueError, match="shape"):
        safety.neighbour_pairs(np.zeros((3, 3)), 1.0)


# ------------------------------------------------------------------ feasibility, deadlock
def test_default_and_checked_distance() -> None:
    assert safety.default_distance(0.1, (0.3, 0.4)) == pytest.approx(1.2)
    assert safety.check_distance(None, 0.1, (0.3, 0.4)) == pytest.approx(1.2)
    assert safety.check_distance(1.5, 0.1, (0.3, 0.4)) == 1.5
    with pytest.raises(ScenarioError) as info:
        safety.check_distance(1.0, 0.1, (0.3, 0.4))
    message = str(info.value)
    assert message.startswith("safety.distance: got 1.0, expected at least")
    assert "1.2" in message and "overlap" in message
    with pytest.raises(ScenarioError, match="robot_radius"):
        safety.check_distance(1.0, -0.1, (0.3, 0.4))


def test_formation_feasibility() -> None:
    ok = safety.formation_feasibility(2.0, 6, 1.0, 1.0, (0.2, 0.0))
    assert ok["feasible"] and ok["reasons"] == []
    assert ok["neighbour_spacing"] == pytest.approx(2.0)
    assert ok["target_clearance"] == pytest.approx(1.8)
    crowded = safety.formation_feasibility(2.0, 13, 1.0, 1.9, (0.2, 0.0))
    assert not crowded["feasible"]
    reasons = crowded["reasons"]
    assert isinstance(reasons, list) and len(reasons) == 2
    assert "sin(pi/13)" in reasons[0] and "virtual target" in reasons[1]
    blocked = safety.formation_feasibility(
        2.0, 6, 1.0, 1.0, (0.2, 0.0), np.array([[2.0, 0.0, 0.1], [9.0, 9.0, 1.0]])
    )
    assert blocked["obstacles"] == [(0, 0, pytest.approx(-0.6))]
    # Neighbours 2 m apart, d = 1: shares hold for a common velocity up to gamma 3 / 8.
    fast = safety.formation_feasibility(2.0, 6, 1.0, 1.0, (0.2, 0.0), speed=0.5, gamma=1.0)
    assert fast["share_speed"] == pytest.approx(0.375)
    assert not fast["feasible"] and "0.375" in str(fast["reasons"])
    p = np.array([[0.0, 0.0], [2.0, 0.0]])
    for speed, changed in ((0.37, False), (0.38, True)):
        # Both moving towards +x: the rear vehicle's half is the binding one.
        u_nom = np.array([[speed, 0.0], [speed, 0.0]])
        u, _ = safety.filter_inputs(p, u_nom, distance=1.0, sensing_radius=3.0, gamma=1.0)
        assert (not np.array_equal(u, u_nom)) == changed
    with pytest.raises(ScenarioError, match=r"^formation.radius: got 2.0, expected"):
        safety.check_formation(2.0, 13, 1.0, 1.0, (0.2, 0.0))
    safety.check_formation(2.0, 1, 1.0, 1.0, (0.2, 0.0))


def test_detect_deadlock() -> None:
    speed = np.array([[0.01, 0.5, 0.0], [0.02, 0.0, 0.0]])
    error = np.array([[1.0, 1.0, 0.01], [1.0, 1.0, 0.01]])
    assert safety.detect_deadlock(speed, error, speed_tol=0.05, error_tol=0.1).tolist() == [
        True,
        False,
        False,
    ]
    assert not safety.detect_deadlock(
        np.zeros((0, 3)), np.zeros((0, 3)), speed_tol=0.05, error_tol=0.1
    ).any()


# ------------------------------------------------------------------ deadlock escape
@given(seeds)
def test_roundabout_input_is_the_counterclockwise_tangent_at_the_same_relative_speed(
    seed: int,
) -> None:
    rng = np.random.default_rng(seed)
    p, c, v, u = rng.normal(size=(4, 2))
    e = np.array(safety.roundabout_input(*p, *c, *v, *u))
    rel, delta = e - v, p - c
    assert np.linalg.norm(rel) == pytest.approx(np.linalg.norm(u - v), rel=1e-12)
    assert abs(delta @ rel) <= 1e-12 * (1 + np.linalg.norm(delta) * np.linalg.norm(rel))
    assert delta[0] * rel[1] - delta[1] * rel[0] >= 0.0  # counterclockwise about the target
    assert safety.roundabout_input(*c, *c, *v, *u) == tuple(u)  # no direction at the centre


def _update(count: int, esc: int, status: int, nom: tuple[float, float], u: tuple[float, float],
            steps: int = 3) -> tuple[int, int]:  # fmt: skip
    # A vehicle at (1, 0) from a target at rest: a nominal with u_y < 0 is clockwise.
    return safety.escape_update(count, esc, status, (1.0, 0.0), (0.0, 0.0, 0.0, 0.0), nom, u,
                                0.01, 0.1, steps)  # fmt: skip


def test_escape_starts_after_the_stall_window_for_a_clockwise_nominal_only() -> None:
    held, cw, ccw, still = safety.CONSTRAINED, (0.0, -1.0), (0.0, 1.0), (0.001, 0.0)
    state = (0, 0)
    for expected in ((1, 0), (2, 0), (0, 1)):
        state = _update(*state, held, cw, still)
        assert state == expected
    # Counterclockwise: it has the right of way and keeps counting, never escapes.
    state = (0, 0)
    for _ in range(10):
        state = _update(*state, held, ccw, still)
    assert state == (10, 0)
    # Any command that is not a stall resets the count.
    assert _update(2, 0, safety.UNCHANGED, cw, still) == (0, 0)  # not held by the filter
    assert _update(2, 0, held, cw, (0.0, -0.05)) == (0, 0)  # moving
    assert _update(2, 0, held, (0.0, -0.05), still) == (0, 0)  # the nominal asks for little
    # An escape lasts while the nominal is clockwise and ends when it turns.
    assert _update(0, 1, held, cw, (0.0, 1.0)) == (0, 1)
    assert _update(0, 1, safety.UNCHANGED, ccw, (0.0, 1.0)) == (0, 0)


@settings(max_examples=6, deadline=None)
@given(seeds, st.sampled_from([None, 0.2]))
def test_escape_keeps_every_constraint_at_every_sampled_point(
    seed: int, period: float | None
) -> None:
    """Single integrators (continuous form, Euler steps) or unicycles (sampled form, held
    inputs, exact arcs) driven through the filter *with* the escape rule: the rule turns
    nominal inputs only, so the distances hold at every dt point as without it."""
    rng = np.random.default_rng(seed)
    n, d, d0, alpha, beta = 5, 0.5, 0.5, 0.2, 0.0
    v_max, omega_max, sub = 0.8, 2.0, 8
    target, tvel = np.zeros(2), np.array([0.05, 0.0])
    eps = 0.0 if period is None else safety.team_deviation_bound(v_max, omega_max, alpha, period)
    d1 = d if period is None else safety.sampled_distances(d, 2 * eps, 1.0)[0]
    pts: list[np.ndarray] = []
    while len(pts) < n:
        q = rng.uniform(-2.5, 2.5, size=2)
        if np.linalg.norm(q - target) >= d1 + 0.3 and all(np.linalg.norm(q - r) >= d1 for r in pts):
            pts.append(q)
    theta = rng.uniform(-math.pi, math.pi, n)
    poses = np.column_stack(
        [np.array(pts) - alpha * np.column_stack([np.cos(theta), np.sin(theta)]), theta]
    )
    # Goals on the far side of the target: the straight paths cross (deadlock-prone).
    goals = -1.5 * np.array(pts) / np.linalg.norm(pts, axis=1)[:, None]
    count, esc = np.zeros(n, int), np.zeros(n, int)
    h = 0.05 if period is None else period / sub
    worst, escapes = math.inf, 0
    for _ in range(150 if period is None else 60):
        p = virtual_point(poses, alpha, beta)
        nom = 1.5 * (goals - p)
        kw: dict = {"period": period, "deviation": eps} if period else {"gamma": 2.0}
        u, status = safety.filter_inputs(
            p, nom, distance=d, sensing_radius=3.0, target=target, target_velocity=tvel,
            target_distance=d0, headings=poses[:, 2], offset=(alpha, beta), v_max=v_max,
            omega_max=omega_max, escaping=esc.astype(bool), **kw,
        )  # fmt: skip
        assume(np.all(status != safety.INFEASIBLE))
        for i in range(n):
            count[i], esc[i] = safety.escape_update(
                count[i], esc[i], status[i], (p[i, 0], p[i, 1]), (*target, *tvel),
                (nom[i, 0], nom[i, 1]), (u[i, 0], u[i, 1]), 0.05, 0.2, 3,
            )  # fmt: skip
        escapes += int(esc.sum())
        v, omega = inverse_input(u, poses[:, 2], alpha, beta)
        for _ in range(1 if period is None else sub):
            if period is None:
                poses[:, :2] = poses[:, :2] + h * u  # headings fixed: the points move by h u
            else:
                poses = arc_step(poses, v, omega, h)
            q = virtual_point(poses, alpha, beta)
            target = target + h * tvel
            gaps = np.linalg.norm(q[:, None] - q[None], axis=2) + np.diag(np.full(n, np.inf))
            worst = min(worst, float(gaps.min()))
    assert worst >= d - 1e-9


# ------------------------------------------------------------------ the sampled form's circle
def _sampled_team(n: int, **updates: object) -> object:
    from encircle import load_scenario

    ring = [["target", 1], ["target", 2]] + [[i, i % n + 1] for i in range(1, n + 1)]
    return load_scenario("paper-experiment").replace(
        **{"vehicles.count": n, "graph.edges": ring, "graph.undirected": True, **updates}
    )


@pytest.mark.parametrize("target", [{}, {"target": {"motion": "circle", "speed": 0.3}}])
def test_sampled_feasibility_uses_the_distances_of_the_kernels(target: dict[str, object]) -> None:
    from encircle.plan import make_plan, safety_constants

    sc = _sampled_team(12, **{"safety.enabled": True, "formation.radius": 3.0, **target})
    report = sc.safety_feasibility()  # type: ignore[attr-defined]
    kernel = safety_constants(make_plan(sc), exact=False)  # type: ignore[arg-type]
    assert report["form"] == "sampled" and report["feasible"]
    assert report["distance"] == kernel.d_pair
    assert report["target_distance"] == kernel.d_target
    lim = sc.safety_limits  # type: ignore[attr-defined]
    assert report["distance"] > lim.distance and report["target_distance"] > lim.target_distance


def test_sampled_feasibility_refuses_a_circle_inside_the_tightened_distance() -> None:
    n = 12
    # A target at rest: the share limit of a moving formation does not bind at the edge.
    on = {"safety.enabled": True, "target.speed": 0.0}
    # The report of the filter-off team gives the distances the filter would use.
    d2 = _sampled_team(n, **{"target.speed": 0.0}).safety_feasibility()["distance"]  # type: ignore[attr-defined]
    d = _sampled_team(n).safety_limits.distance  # type: ignore[attr-defined]
    edge = d2 / (2.0 * math.sin(math.pi / n))  # neighbours exactly d_2 apart
    assert edge > 1.01 * d / (2.0 * math.sin(math.pi / n))
    _sampled_team(n, **on, **{"formation.radius": edge * (1 + 1e-9)})
    with pytest.raises(ScenarioError, match=r"^formation.radius: .*sampled form's distance d_2"):
        _sampled_team(n, **on, **{"formation.radius": edge * (1 - 1e-9)})
    # Between the continuous and the sampled limit: exact mode takes the circle, sampled not.
    between = 0.5 * (edge + d / (2.0 * math.sin(math.pi / n)))
    _sampled_team(n, **on, **{"formation.radius": between, "mode": "exact"})
    with pytest.raises(ScenarioError, match=r"^formation.radius: "):
        _sampled_team(n, **on, **{"formation.radius": between})
    # The target's keep-out disc, tightened the same way: three vehicles, the target binds.
    form = _sampled_team(3).safety_feasibility()  # type: ignore[attr-defined]
    near = 0.1 + form["target_distance"]  # xi - |r_d| = d_2 of the target
    _sampled_team(3, **on, **{"formation.radius": near * (1 + 1e-9)})
    with pytest.raises(ScenarioError, match=r"the target distance .* \(the sampled form's d_2\)"):
        _sampled_team(3, **on, **{"formation.radius": near * (1 - 1e-9)})


# ------------------------------------------------------------------ Case 1, paired
def test_the_filter_does_not_stop_case1_enclosing_in_paired_trials() -> None:
    """Case 1 from random starts (seed 11), the filter off and on, trial by trial.

    A trial whose first draw of starts is safe (no redraw) starts from the same poses
    with the same noise in both runs (the noise is drawn after the poses), so the filter
    is the only difference. At most 1 % of the paired trials that meet C1-C3 without
    the filter miss with it (here 1 of 138), and each such miss meets C1 and C2 (the
    team encloses the target) with a heading error within 0.02 rad of the filter-off
    one's: a late arrival whose headings are still settling, not a team kept from its
    circle. Not zero: on 10,000 trials on the same draws 5 of 6723 miss so
    (docs/safety.md section 11).
    """
    from encircle import load_scenario, simulate
    from encircle.report import HEADING_TOL, RADIUS_TOL, SPACING_TOL

    trials = 500
    sc = load_scenario("paper-sim-case1")
    xi, n = sc.formation.radius, sc.vehicles.count

    def met(m: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        c12 = (m["final_max_abs_err_radius"] < RADIUS_TOL * xi) & (
            m["final_max_abs_err_spacing"] < SPACING_TOL * 2 * math.pi / n
        )
        return c12, c12 & (m["final_max_abs_err_heading"] < HEADING_TOL)

    off = simulate(sc, trials=trials, seed=11, record="metrics").trial_metrics
    on_sc = sc.replace(**{"safety.enabled": True})
    on = simulate(on_sc, trials=trials, seed=11, record="metrics").trial_metrics
    same = on["start_redraws"] == 0
    met_off = met(off)[1] & same
    c12_on, met_on = met(on)
    # Enough pairs, and enough of them with the filter at work (a collision without it).
    assert same.sum() >= trials // 3
    assert (met_off & (off["collisions"] > 0)).sum() >= trials // 10
    assert np.all(on["collisions"] == 0)
    lost = np.flatnonzero(met_off & ~met_on)
    assert lost.size <= 0.01 * met_off.sum(), f"trials {lost.tolist()}"
    assert np.all(c12_on[lost])
    shift = on["final_max_abs_err_heading"][lost] - off["final_max_abs_err_heading"][lost]
    assert np.all(np.abs(shift) < 0.02)


@pytest.mark.parametrize("n", [6, 40])
def test_safe_starts_are_safe_and_those_of_the_plain_redraw_loop(n: int) -> None:
    """plan.safe_poses (earlier points looked up by cells) draws the poses and redraws of
    the loop that compares each draw with every earlier point, and they are safe."""
    from encircle import load_scenario
    from encircle.plan import make_plan, safe_poses, trial_rng

    ring = [["target", 1], ["target", 2]] + [[i, i % n + 1] for i in range(1, n + 1)]
    sc = load_scenario("paper-sim-case1").replace(
        **{"safety.enabled": True, "vehicles.count": n, "graph.edges": ring,
           "formation.radius": 5.0, "vehicles.initial_region": {"x": [-4, 4], "y": [-5, 3]}}
    )  # fmt: skip
    plan = make_plan(sc)
    lim = sc.safety_limits
    alpha, beta = sc.vehicles.offset
    lo, hi = np.array([-4.0, -5.0, 0.0]), np.array([4.0, 3.0, 2 * math.pi])

    def plain(rng: np.random.Generator) -> tuple[np.ndarray, int]:
        poses, points, redraws = np.empty((n, 3)), np.empty((n, 2)), 0
        for i in range(n):
            while True:
                pose = lo + (hi - lo) * rng.random(3)
                c, s = math.cos(pose[2]), math.sin(pose[2])
                p = pose[:2] + np.array([alpha * c - beta * s, alpha * s + beta * c])
                near = np.hypot(*(points[:i] - p).T) < lim.distance
                if not near.any() and math.hypot(*p) >= lim.target_distance:
                    break
                redraws += 1
            poses[i], points[i] = pose, p
        return poses, redraws

    total = 0
    for trial in range(20):
        poses, redraws = safe_poses(plan, trial_rng(3, trial), lo, hi)
        ref, ref_redraws = plain(trial_rng(3, trial))
        assert np.array_equal(poses, ref) and redraws == ref_redraws
        total += redraws
        p = virtual_point(poses, alpha, beta)
        gaps = np.linalg.norm(p[:, None] - p[None], axis=2) + np.diag(np.full(n, np.inf))
        assert gaps.min() >= lim.distance
        assert np.linalg.norm(p, axis=1).min() >= lim.target_distance
    assert total > 0  # the redraws were exercised


def test_the_arc_bound_by_hand() -> None:
    # eps = (|v| + |omega| |r_d|) T_s min(|omega| T_s / 2, 2): v = 0.5 m/s, omega = 1.2 rad/s,
    # |r_d| = 0.2 m, T_s = 0.2 s: (0.5 + 0.24) 0.2 min(0.12, 2) = 0.01776 m.
    assert safety.arc_deviation_bound(0.5, -1.2, 0.2, 0.2) == pytest.approx(0.01776, rel=1e-12)
    assert safety.arc_deviation_bound(-0.5, 1.2, 0.2, 0.2) == pytest.approx(0.01776, rel=1e-12)
    # A turn of more than 4 rad in a hold: the factor is 2 (|R - I| <= 2), (0.5 + 6) 0.2 2.
    assert safety.arc_deviation_bound(0.5, 30.0, 0.2, 0.2) == pytest.approx(2.6, rel=1e-12)
    assert safety.team_deviation_bound(0.5, 1.2, 0.2, 0.2) == pytest.approx(0.01776, rel=1e-12)
    assert safety.team_deviation_bound(0.5, math.inf, 0.2, 0.2) == math.inf
    assert safety.team_deviation_bound(math.inf, 1.2, 0.2, 0.2) == math.inf
    # The sampled form at d = d_0 = 0.4 m, |r_d| = 0.1 m, T_s = 0.2 s, no limits: caps
    # 1 d / T_s = 2 m/s and 0.5 / T_s = 2.5 rad/s, eps = (2 + 0.25) 0.2 min(0.25, 2) = 0.1125;
    # d_1 = 0.4 + 2 eps = 0.625, d_2^2 = d_1^2 + 2 eps (2 d_1 + 2 eps).
    form = safety.sampled_form(0.4, 0.4, 0.1, 0.2, None, None, 0.01)
    assert (form.v_cap, form.omega_cap, form.gamma) == pytest.approx((2.0, 2.5, 5.0))
    assert form.deviation == pytest.approx(0.1125, rel=1e-12)
    assert form.distance == pytest.approx(math.sqrt(0.625**2 + 0.225 * 1.475), rel=1e-12)
    e0 = 0.1125 + 0.01
    assert form.target_distance == pytest.approx(
        math.sqrt((0.4 + e0) ** 2 + e0 * (2 * (0.4 + e0) + e0)), rel=1e-12
    )


def test_qp2_finds_the_vertex_past_a_pair_of_parallel_lines() -> None:
    # Lines 0 and 1 are parallel (x >= 1, x >= 0.5); the minimiser from the origin is
    # (1, 1), the vertex of lines 0 and 2, enumerated after the parallel pair is skipped.
    a = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    b = np.array([1.0, 0.5, 1.0])
    assert safety.solve_qp2(np.zeros(2), a, b, 3) == (1.0, 1.0, safety.CONSTRAINED)


def test_formation_feasibility_tests_every_given_centre() -> None:
    # The obstacle crosses the circle about the second centre only; the report names it.
    obstacles = np.array([[6.0, 0.0, 0.1]])
    centers = np.array([[0.0, 0.0], [4.0, 0.0], [8.0, 8.0]])
    report = safety.formation_feasibility(2.0, 6, 1.0, 1.0, (0.2, 0.0), obstacles, centers=centers)
    assert report["obstacles"] == [(0, 1, pytest.approx(-0.6))]
    assert not safety.formation_feasibility(2.0, 6, 1.0, 1.0, (0.2, 0.0), obstacles)["obstacles"]


def test_the_team_filters_defaults_and_keywords() -> None:
    # The offset defaults to r_d = (1, 0): heading 0, v = u_x, so a nominal (2, 0) under
    # v_max = 0.5 becomes (0.5, 0) (with beta = 1 it would be cut along u_x + u_y).
    u, status = safety.filter_inputs(
        np.zeros((1, 2)), np.array([[2.0, 0.0]]), distance=0.5, sensing_radius=1.0,
        headings=np.zeros(1), v_max=0.5,
    )  # fmt: skip
    np.testing.assert_allclose(u, [[0.5, 0.0]], atol=1e-12)
    assert status.tolist() == [safety.CONSTRAINED]
    # Everything after the points and the inputs is by keyword.
    with pytest.raises(TypeError):
        safety.filter_inputs(np.zeros((1, 2)), np.zeros((1, 2)), 0.5, 1.0)  # type: ignore[misc]


def test_sampled_feasibility_keeps_obstacles_at_their_tightened_distance() -> None:
    # d = d_0 = 0.4 m, |r_d| = 0.1 m, T_s = 0.2 s: eps = 0.1125 m (by hand above); an
    # obstacle of radius 0.1 m with the margin d / 2 keeps rho_o + mu = 0.3 m, d_1 =
    # 0.4125 m, d_2 = sqrt(d_1^2 + eps (2 d_1 + eps)) = 0.525 m. One 0.47 m from the circle
    # is clear of d_1 but not of d_2, the distance the sampled filter's half-plane keeps.
    form = safety.sampled_form(0.4, 0.4, 0.1, 0.2, None, None, 0.0)
    d2 = math.sqrt(0.4125**2 + 0.1125 * (2 * 0.4125 + 0.1125))
    obstacle = np.array([[3.47, 0.0, 0.1]])
    sampled = safety.formation_feasibility(3.0, 6, 0.4, 0.4, (0.1, 0.0), obstacle, form=form)
    assert sampled["obstacles"] == [(0, 0, pytest.approx(0.47 - d2, rel=1e-9))]
    assert not safety.formation_feasibility(3.0, 6, 0.4, 0.4, (0.1, 0.0), obstacle)["obstacles"]
