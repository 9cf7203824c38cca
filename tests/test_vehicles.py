"""Unicycle, virtual vehicle and the input transformation (4)-(10)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle import ScenarioError
from encircle.vehicles import (
    VehicleParams,
    arc_step,
    input_matrix,
    inverse_input,
    saturate,
    unicycle_rhs,
    virtual_point,
)

finite = st.floats(-5, 5, allow_nan=False)
alphas = st.floats(0.05, 1.0) | st.floats(-1.0, -0.05)


@given(st.floats(-10, 10), alphas, finite, finite, finite)
def test_closed_form_inverse_matches_numerical_inverse(
    theta: float, alpha: float, beta: float, ux: float, uy: float
) -> None:
    b = input_matrix(np.array(theta), alpha, beta)
    assert np.linalg.det(b) == pytest.approx(alpha)
    v, omega = inverse_input(np.array([ux, uy]), np.array(theta), alpha, beta)
    np.testing.assert_allclose([v, omega], np.linalg.solve(b, [ux, uy]), atol=1e-9, rtol=1e-9)


@given(st.floats(-3, 3), alphas, finite, finite, finite)
def test_virtual_point_moves_with_u(
    theta: float, alpha: float, beta: float, ux: float, uy: float
) -> None:
    pose = np.array([0.3, -0.7, theta])
    u = np.array([ux, uy])
    v, omega = inverse_input(u, np.array(theta), alpha, beta)
    # Chain rule: d r_vv / dt = d r / dt + theta' d Rot(theta) r_d / d theta.
    d = unicycle_rhs(np.array(theta), v, omega)
    c, s = np.cos(theta), np.sin(theta)
    drvv = d[:2] + omega * np.array([-alpha * s - beta * c, alpha * c - beta * s])
    np.testing.assert_allclose(drvv, u, atol=1e-9)
    # And along an exact arc the finite difference tends to u at first order.
    h = 1e-6
    moved = virtual_point(arc_step(pose, v, omega, h), alpha, beta)
    fd = (moved - virtual_point(pose, alpha, beta)) / h
    np.testing.assert_allclose(fd, u, atol=1e-4 * (1 + abs(omega)) * (1 + np.hypot(ux, uy)))


def test_arc_step_is_exact() -> None:
    pose = np.array([1.0, 2.0, 0.4])
    v, omega, h = 0.7, 1.3, 0.9
    # Integrate (4) with many tiny RK4 steps and compare.
    x = pose.copy()
    n = 2000
    dt = h / n
    for _ in range(n):
        k1 = unicycle_rhs(x[2], v, omega)
        k2 = unicycle_rhs(x[2] + 0.5 * dt * k1[2], v, omega)
        k3 = unicycle_rhs(x[2] + 0.5 * dt * k2[2], v, omega)
        k4 = unicycle_rhs(x[2] + dt * k3[2], v, omega)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(arc_step(pose, np.array(v), np.array(omega), h), x, atol=1e-12)
    # omega = 0 is a straight segment.
    straight = arc_step(pose, np.array(v), np.array(0.0), h)
    np.testing.assert_allclose(
        straight[:2], pose[:2] + v * h * np.array([np.cos(0.4), np.sin(0.4)])
    )


def test_saturation_keeps_curvature() -> None:
    v, omega = saturate(np.array([2.0, 0.1]), np.array([1.0, 5.0]), 0.5, 2.0)
    np.testing.assert_allclose(v, [0.5, 0.04])
    np.testing.assert_allclose(omega, [0.25, 2.0])
    np.testing.assert_allclose(v / omega, [2.0, 0.02])


def test_alpha_zero_is_rejected() -> None:
    with pytest.raises(ScenarioError, match=r"vehicles.offset\[0\]: got alpha = 0.0"):
        VehicleParams(0.0, 0.1)
    with pytest.raises(ScenarioError, match=r"vehicles.v_max"):
        VehicleParams(0.2, 0.0, v_max=-1.0)
