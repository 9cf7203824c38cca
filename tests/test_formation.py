"""Enclosing positions (16) and (25)-(26), and the limits (30)-(31)."""

from __future__ import annotations

import numpy as np
import pytest

import encircle
from encircle.formation import (
    adaptive_angle,
    circle_positions,
    default_angles,
    heading_statistic,
    positions_from_angle,
    speed_statistic,
    wrap_angle,
)
from encircle.graph import TARGET, Graph


def test_circle_positions_16() -> None:
    r = circle_positions(2.0, default_angles(6))
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 2.0)
    np.testing.assert_allclose(r[1], 2.0 * np.array([np.cos(np.pi / 3), np.sin(np.pi / 3)]))


def test_adaptive_limits_30_31() -> None:
    a = default_angles(6)
    psi = np.full(6, 0.4)
    slow = adaptive_angle(psi, a, 10.0, np.zeros(6))
    np.testing.assert_allclose(slow, psi + a)  # (30): (16) rotated by psi
    fast = adaptive_angle(psi, a, 10.0, np.full(6, 5.0))
    np.testing.assert_allclose(fast, psi, atol=1e-20)  # (31): every R_i ahead of the target


def test_positions_derivative_is_exact() -> None:
    ang = np.array([0.3, 1.0])
    rate = np.array([0.2, -0.5])
    h = 1e-6
    r, rd = positions_from_angle(2.0, ang, rate)
    rp, _ = positions_from_angle(2.0, ang + h * rate, None)
    rm, _ = positions_from_angle(2.0, ang - h * rate, None)
    np.testing.assert_allclose((rp - rm) / (2 * h), rd, atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 2.0)


def test_statistics_mean_and_sum() -> None:
    g = Graph.from_edges(3, [[TARGET, 1], [1, 2], [TARGET, 2], [2, 3]])
    theta = np.array([[0.1, 0.5, 3.0]])
    b = g.leader_mask.astype(float)
    psi = heading_statistic(theta, 0.3, g.vehicle_adjacency, b, "mean")
    assert psi[0, 1] == pytest.approx(
        np.arctan2(np.sin(0.1) + np.sin(0.3), np.cos(0.1) + np.cos(0.3))
    )
    assert psi[0, 2] == pytest.approx(0.5)
    lit = heading_statistic(theta, 0.3, g.vehicle_adjacency, b, "sum")
    assert lit[0, 1] == pytest.approx(0.4)
    sp = speed_statistic(
        np.array([[1.0, 2.0, 3.0]]),
        np.full((1, 3), 4.0),
        g.vehicle_adjacency,
        b,
        g.in_degree,
        "mean",
    )
    np.testing.assert_allclose(sp[0], [4.0, 2.5, 2.0])


def test_wrap() -> None:
    np.testing.assert_allclose(
        wrap_angle(np.array([np.pi + 0.1, -np.pi - 0.1])), [-np.pi + 0.1, np.pi - 0.1]
    )


def _case2(**updates: object) -> encircle.Scenario:
    return encircle.load_scenario("paper-sim-case2").replace(
        **{"filter.enabled": False, "sensor.covariance": 0.0, **updates}
    )


def test_reference_rules_enclose_and_concentrate() -> None:
    # The preset's reading: bounded speeds, C1 met, spacing compressed toward the heading.
    r = encircle.simulate(_case2(duration=40.0, dt=0.02))
    speed = np.hypot(r["u_x"][0, -100:], r["u_y"][0, -100:])
    assert speed.max() < 0.3  # the target moves at 0.048 m/s at t = 40 s
    assert r.metrics["final_max_abs_err_radius"] < 1e-3
    ang = wrap_angle(np.arctan2(r["R_y"][0, -1], r["R_x"][0, -1]) - r["target_theta"][-1])
    # The assigned 60-degree spacing shrinks with the speed, as (25) intends.
    spread = np.ptp(np.unwrap(np.sort(np.mod(ang, 2 * np.pi))))
    assert spread < 2 * np.pi * 5 / 6 * 0.9


def test_body_heading_rule_spins_documented() -> None:
    # The finding documented in docs/paper-notes.md: with the neighbours' body headings
    # the whole team rotates round the target at about xi * (pi/2) / tau.
    r = encircle.simulate(_case2(duration=30.0, dt=0.02, **{"formation.heading_rule": "mean"}))
    speed = np.hypot(r["u_x"][0, -200:], r["u_y"][0, -200:]).mean()
    assert speed > 20 * 0.036  # far above the target's speed (0.036 m/s at t = 30 s)
