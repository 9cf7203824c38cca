"""Target motion models (11) and the virtual target (12)."""

from __future__ import annotations

import numpy as np
import pytest

import encircle
from encircle import (
    CallableTarget,
    CircleTarget,
    LineTarget,
    RampTarget,
    ScenarioError,
    WaypointsTarget,
)
from encircle.targets import Target, virtual_target

MODELS: list[Target] = [
    LineTarget((1.0, -2.0), 0.3, 0.06),
    RampTarget((0.0, 0.0), -1.0, 0.0012),
    CircleTarget((2.0, 1.0), 3.0, 0.5, 0.7),
    WaypointsTarget(((0.0, 0.0), (3.0, 0.0), (3.0, 4.0)), 0.5),
    CallableTarget(
        lambda t: (
            (np.cos(0.2 * t), np.sin(0.2 * t)),
            (-0.2 * np.sin(0.2 * t), 0.2 * np.cos(0.2 * t)),
        )
    ),
]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_velocity_and_turn_rate_are_derivatives(model: Target) -> None:
    t = np.linspace(0.5, 7.5, 400)
    h = 1e-5
    s = model.evaluate(t)
    fwd, bwd = model.evaluate(t + h), model.evaluate(t - h)
    smooth = np.all(np.abs(fwd.theta - bwd.theta) < 1e-3, axis=-1)  # not at a corner
    np.testing.assert_allclose(((fwd.r - bwd.r) / (2 * h))[smooth], s.v[smooth], atol=1e-6)
    if not isinstance(model, CallableTarget):
        dth = (fwd.theta - bwd.theta) / (2 * h)
        np.testing.assert_allclose(dth[smooth], s.omega[smooth], atol=1e-6)
    moving = np.linalg.norm(s.v, axis=1) > 1e-9
    heading = np.arctan2(s.v[moving, 1], s.v[moving, 0])
    np.testing.assert_allclose(np.cos(heading - s.theta[moving]), 1.0, atol=1e-6)


def test_heading_defined_at_rest() -> None:
    ramp = RampTarget((0.0, 0.0), 1.2, 0.001)
    s = ramp.evaluate(np.array([0.0]))
    assert s.theta[0] == pytest.approx(1.2)  # not atan2(0, 0) = 0
    still = LineTarget((0.0, 0.0), -2.0, 0.0).evaluate(np.array([0.0, 5.0]))
    np.testing.assert_allclose(still.theta, -2.0)
    stop = WaypointsTarget(((0.0, 0.0), (0.0, 1.0)), 1.0).evaluate(np.array([5.0]))
    assert stop.theta[0] == pytest.approx(np.pi / 2) and np.all(stop.v == 0)
    # A user path that waits, then moves along -y: the heading before it moves is -pi/2.
    wait = CallableTarget(lambda t: ((0.0, -max(t - 1, 0.0)), (0.0, -1.0 if t > 1 else 0.0)))
    st = wait.evaluate(np.array([0.0, 0.5, 2.0]))
    np.testing.assert_allclose(st.theta, -np.pi / 2)


def test_circle_closed_form() -> None:
    c = CircleTarget((0.0, 0.0), 2.0, 1.0, 0.0)
    s = c.evaluate(np.array([np.pi]))  # pi s at 0.5 rad/s: a quarter turn
    np.testing.assert_allclose(s.r[0], [0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(s.v[0], [-1.0, 0.0], atol=1e-12)
    assert s.theta[0] == pytest.approx(np.pi)
    assert s.omega[0] == pytest.approx(0.5)
    assert c.max_speed(10.0) == 1.0


def test_virtual_target_derivative() -> None:
    c = CircleTarget((0.0, 0.0), 2.0, 0.8, 0.3)
    t = np.linspace(0, 5, 50)
    h = 1e-6
    r, v = virtual_target(c.evaluate(t), 0.2, -0.1)
    rp, _ = virtual_target(c.evaluate(t + h), 0.2, -0.1)
    rm, _ = virtual_target(c.evaluate(t - h), 0.2, -0.1)
    np.testing.assert_allclose((rp - rm) / (2 * h), v, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(r - c.evaluate(t).r, axis=1), np.hypot(0.2, 0.1))


def test_bad_models() -> None:
    with pytest.raises(ScenarioError, match=r"target.radius"):
        CircleTarget(radius=0.0)
    with pytest.raises(ScenarioError, match=r"target.points\[1\]"):
        WaypointsTarget(((0.0, 0.0), (0.0, 0.0)))
    with pytest.raises(ScenarioError, match=r"target.points"):
        WaypointsTarget(((0.0, 0.0),))


# ------------------------------------------------------------------ the ramp's speed cap
def test_capped_ramp_holds_the_cap_and_stays_continuous() -> None:
    ramp = RampTarget((1.0, -0.5), 0.4, 0.0012, speed_cap=0.06)
    t_c = 50.0  # 0.06 / 0.0012
    s = ramp.evaluate(np.array([0.0, 25.0, t_c, 60.0, 80.0]))
    speed = np.linalg.norm(s.v, axis=1)
    np.testing.assert_allclose(speed, [0.0, 0.03, 0.06, 0.06, 0.06], atol=1e-15)
    # Distance: the ramp's 0.5 a t_c^2 = 1.5 m, then 0.06 m/s.
    travelled = np.linalg.norm(s.r - [1.0, -0.5], axis=1)
    np.testing.assert_allclose(travelled, [0.0, 0.375, 1.5, 2.1, 3.3], atol=1e-12)
    np.testing.assert_allclose(s.theta, 0.4)
    np.testing.assert_allclose(s.omega, 0.0)
    assert ramp.max_speed(80.0) == 0.06 and ramp.max_speed(10.0) == pytest.approx(0.012)


@pytest.mark.parametrize("h", [1e-3, 1e-5])
def test_capped_ramp_derivative_across_the_corner(h: float) -> None:
    """Central differences of r and of r_vobj (12) equal v and v_vobj on both sides of t_c."""
    ramp = RampTarget((0.0, 0.0), -1.0, 0.0012, speed_cap=0.06)
    t = 50.0 + np.array([-0.5, -0.01, -2 * h, 0.0, 2 * h, 0.01, 0.5])
    s = ramp.evaluate(t)
    fwd, bwd = ramp.evaluate(t + h), ramp.evaluate(t - h)
    # At t_c the difference straddles the corner; the one-sided accelerations differ
    # by a, so the central difference is off by at most a h / 4 there.
    np.testing.assert_allclose((fwd.r - bwd.r) / (2 * h), s.v, atol=0.0012 * h / 4 + 1e-12)
    _, v = virtual_target(s, 0.2, 0.05)
    rp, _ = virtual_target(fwd, 0.2, 0.05)
    rm, _ = virtual_target(bwd, 0.2, 0.05)
    np.testing.assert_allclose((rp - rm) / (2 * h), v, atol=0.0012 * h / 4 + 1e-12)
    # The velocity itself has no jump at the corner.
    below, above = ramp.evaluate(np.array([50.0 - 1e-9, 50.0 + 1e-9])).v
    np.testing.assert_allclose(below, above, atol=1e-11)


def test_uncapped_ramp_is_unchanged() -> None:
    t = np.linspace(0.0, 80.0, 8001)
    s = RampTarget((0.5, 0.0), 0.3, 0.0012).evaluate(t)
    d = np.array([np.cos(0.3), np.sin(0.3)])
    assert np.array_equal(s.r, np.array([0.5, 0.0]) + (0.5 * 0.0012 * t**2)[:, None] * d)
    assert np.array_equal(s.v, (0.0012 * t)[:, None] * d)
    # A cap the ramp never reaches gives the same bits.
    high = RampTarget((0.5, 0.0), 0.3, 0.0012, speed_cap=1.0).evaluate(t)
    assert all(np.array_equal(a, b) for a, b in zip(s, high, strict=True))


def test_ramp_cap_from_a_scenario() -> None:
    sc = encircle.load_scenario({"target": {"motion": "ramp", "max_speed": 0.05}})
    target = sc.build_target()
    assert isinstance(target, RampTarget) and target.speed_cap == 0.05
    assert encircle.load_scenario({"target": {"motion": "ramp"}}).build_target() == RampTarget()
    with pytest.raises(ScenarioError, match=r"^target\.max_speed: got -0\.1, expected"):
        encircle.load_scenario({"target": {"motion": "ramp", "max_speed": -0.1}})
    with pytest.raises(ScenarioError, match=r"^target\.max_speed: got nan, expected a speed"):
        RampTarget(speed_cap=float("nan"))


def test_a_cap_never_reached_leaves_a_run_bit_identical() -> None:
    sc = encircle.load_scenario("paper-sim-case2").replace(duration=2.0, dt=0.05)
    plain = encircle.simulate(sc)
    capped = encircle.simulate(sc.replace(**{"target.max_speed": 1.0}))
    for name, values in plain.data.items():
        assert np.array_equal(values, capped.data[name], equal_nan=True), name
