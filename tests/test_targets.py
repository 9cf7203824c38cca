"""Target motion models (11) and the virtual target (12)."""

from __future__ import annotations

import numpy as np
import pytest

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
