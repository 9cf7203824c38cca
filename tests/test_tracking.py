"""The leaders' Kalman filter of the target (encircle.tracking) and the estimated mode."""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

import encircle
from encircle import ScenarioError
from encircle.plan import draw_trials, make_plan, time_grid
from encircle.tracking import (
    ACCEL_PRIOR,
    SPEED_PRIOR,
    kinematics,
    nca_model,
    track,
    tracking_gains,
)


# ------------------------------------------------------------------ the model
@settings(max_examples=20, deadline=None)
@given(
    period=st.floats(0.01, 1.0),
    jerk=st.floats(1e-8, 1.0),
    var=st.floats(1e-4, 0.1),
)
def test_gains_converge_to_the_steady_state_of_the_riccati_equation(
    period: float, jerk: float, var: float
) -> None:
    phi, q = nca_model(period, jerk)
    w = var * np.eye(2)
    h = np.zeros((2, 6))
    h[:, :2] = np.eye(2)
    # The prediction covariance of the steady state solves the discrete algebraic
    # Riccati equation of the filter (the control one with A = Phi^T, B = H^T).
    pm = sla.solve_discrete_are(phi.T, h.T, q, w)
    k_inf = pm @ h.T @ np.linalg.inv(h @ pm @ h.T + w)
    gains = tracking_gains(period, jerk, w, 4000).gain
    np.testing.assert_allclose(gains[-1], k_inf, rtol=1e-6, atol=1e-9)


def test_the_process_covariance_is_that_of_white_jerk() -> None:
    # Q = q int_0^T e^{A s} b b^T e^{A^T s} ds with A the triple integrator, b = [0, 0, 1].
    t, q = 0.3, 0.7
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    s = np.linspace(0.0, t, 20001)
    vals = np.array([sla.expm(a * x)[:, 2] for x in s])
    integ = np.trapezoid(vals[:, :, None] * vals[:, None, :], s, axis=0)
    phi, cov = nca_model(t, q)
    np.testing.assert_allclose(phi[::2, ::2], sla.expm(a * t), rtol=1e-14)
    np.testing.assert_allclose(cov[::2, ::2], q * integ, rtol=1e-6)


@settings(max_examples=15, deadline=None)
@given(
    samples=st.integers(2, 25),
    period=st.floats(0.05, 0.5),
    var=st.floats(1e-3, 0.1),
    seed=st.integers(0, 2**31),
)
def test_without_process_noise_the_filter_is_the_regularised_least_squares_fit(
    samples: int, period: float, var: float, seed: int
) -> None:
    # With q = 0 the track is one quadratic, and the filter's state at the last sample is
    # the minimiser of the measurement misfit plus the prior on the velocity and
    # acceleration at the first sample (the first measurement sets the position).
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(samples, 2))
    est = track(z, period, 0.0, var * np.eye(2))[-1]
    phi, _ = nca_model(period, 0.0)
    rows, rhs = [], []
    for j in range(samples):
        back = np.linalg.matrix_power(phi, j - (samples - 1))  # x_j = Phi^(j - S + 1) x_S
        rows.append(back[:2] / math.sqrt(var))
        rhs.append(z[j] / math.sqrt(var))
    first = np.linalg.matrix_power(phi, -(samples - 1))
    rows += [first[2:4] / SPEED_PRIOR, first[4:] / ACCEL_PRIOR]
    rhs += [np.zeros(2), np.zeros(2)]
    fit = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    np.testing.assert_allclose(est, fit, rtol=1e-7, atol=1e-9)


def test_the_heading_and_turn_rate_of_a_circle() -> None:
    # A noise-free circle: r = R [cos(w t), sin(w t)], speed R w, heading w t + pi/2.
    radius, rate, period = 2.0, 0.1, 0.2
    t = period * np.arange(600)
    z = radius * np.stack([np.cos(rate * t), np.sin(rate * t)], axis=-1)
    gains = tracking_gains(period, 1e-4, np.zeros((2, 2)), t.size)
    vel, heading, turn = kinematics(
        track(z, period, 1e-4, np.zeros((2, 2))), gains.velocity_variance
    )
    tail = slice(300, None)
    np.testing.assert_allclose(np.hypot(*vel[tail].T), radius * rate, rtol=1e-3)
    wrapped = np.angle(np.exp(1j * (heading[tail] - (rate * t[tail] + math.pi / 2))))
    assert np.max(np.abs(wrapped)) < 1e-3
    np.testing.assert_allclose(turn[tail], rate, rtol=1e-3)


def test_no_turn_rate_below_the_velocity_uncertainty() -> None:
    states = np.array([[0.0, 0.0, 0.01, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0, 0.0, 1.0]])
    _, _, turn = kinematics(states, np.array([1e-3, 1e-3]))
    assert turn[0] == 0.0 and turn[1] == pytest.approx(1.0)


# ------------------------------------------------------------- in the kernels
def _estimated(name: str, **keys: Any) -> encircle.Scenario:
    return encircle.load_scenario(name).replace(**{"filter.target_velocity": "estimated", **keys})


SHORT = {"duration": 6.0}


@pytest.mark.parametrize(
    ("name", "schedule"),
    [
        ("paper-sim-case1", "trials"),
        ("paper-sim-case1", "vehicles"),
        ("paper-experiment", "trials"),
        ("paper-experiment", "vehicles"),
    ],
)
def test_the_compiled_estimates_equal_the_numpy_filter(name: str, schedule: str) -> None:
    sc = _estimated(name, **SHORT)
    res = encircle.simulate(sc, trials=2, seed=7, schedule=schedule)
    plan = make_plan(sc)
    grid = time_grid(sc)
    draws = draw_trials(plan, grid, 7, 0, 2)
    jerk, period = sc.filter.jerk_density, grid.sensor_period
    states = track(np.moveaxis(draws.measurements, 2, 1), period, jerk, sc.covariance)
    vvar = tracking_gains(period, jerk, sc.covariance, grid.n_samples).velocity_variance
    vel, heading, turn = kinematics(states, vvar)  # (T, m, S, ...)
    at = grid.sample_index  # the sample held at each step
    lead = plan.leaders
    for got, want in (
        (res["est_vx"], vel[..., 0]),
        (res["est_vy"], vel[..., 1]),
        (res["est_theta"], heading),
        (res["est_omega"], turn),
    ):
        np.testing.assert_allclose(
            got[:, :, lead], np.moveaxis(want[:, :, at], 1, 2), rtol=1e-9, atol=1e-12
        )
        followers = np.setdiff1d(np.arange(plan.n), lead)
        assert np.isnan(got[:, :, followers]).all()
    np.testing.assert_array_equal(res["target_vx"], plan.target.evaluate(res.time).v[:, 0])


@pytest.mark.parametrize("name", ["paper-sim-case1", "paper-experiment"])
@pytest.mark.parametrize("schedule", ["trials", "vehicles"])
def test_the_velocity_error_on_the_fly_equals_its_numpy_definition(
    name: str, schedule: str
) -> None:
    sc = _estimated(name, **SHORT)
    full = encircle.simulate(sc, trials=2, seed=3, schedule=schedule)
    fly = encircle.simulate(sc, trials=2, seed=3, schedule=schedule, record="metrics")
    want = full.trial_metrics["target_velocity_rmse"]
    assert np.all(np.isfinite(want)) and np.all(want > 0)
    np.testing.assert_allclose(fly.trial_metrics["target_velocity_rmse"], want, rtol=1e-9)
    # Every other metric is computed as in the other modes.
    for key, value in full.trial_metrics.items():
        np.testing.assert_allclose(fly.trial_metrics[key], value, rtol=1e-9, err_msg=key)


def test_the_other_modes_report_no_velocity_error() -> None:
    sc = encircle.load_scenario("paper-experiment").replace(duration=2.0)
    for record in ("full", "metrics"):
        res = encircle.simulate(sc, record=record)
        assert res.metrics["target_velocity_rmse"] is None
        assert "est_vx" not in res.data


def test_case1_meets_c1_with_the_estimated_velocity() -> None:
    res = encircle.simulate(_estimated("paper-sim-case1"), record="metrics")
    m = res.metrics
    assert m["final_max_abs_err_radius"] < 0.05
    # The estimate's error is reported, and it is an error (neither zero nor the speed).
    vel = m["target_velocity_rmse"]
    assert vel is not None and 0.0 < vel < 0.06


def test_the_estimated_mode_uses_the_estimates() -> None:
    # Noise-free measurements of a straight line: the estimates converge on the truth, so
    # the run approaches the measured-mode run; at the start they differ.
    sc = encircle.load_scenario("paper-experiment").replace(
        **{"sensor.covariance": 0.0, "duration": 40.0}
    )
    exact = encircle.simulate(sc)
    est = encircle.simulate(sc.replace(**{"filter.target_velocity": "estimated"}))
    gap = np.abs(est["x"] - exact["x"]).max(axis=(0, 2))
    assert gap[10] > 1e-3
    assert gap[-1] < 1e-3 * gap[10]


def test_the_estimated_mode_is_refused_with_the_speed_adaptive_formation() -> None:
    with pytest.raises(ScenarioError, match=r"filter\.target_velocity") as info:
        _estimated("paper-sim-case2")
    assert "\n" not in str(info.value)


def test_a_saved_run_keeps_the_estimates(tmp_path: Any) -> None:
    res = encircle.simulate(_estimated("paper-experiment", duration=2.0), trials=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        encircle.save_result(res, tmp_path / "run")
    back = encircle.load_result(tmp_path / "run")
    for name in ("est_vx", "est_vy", "est_theta", "est_omega", "target_vx", "target_vy"):
        np.testing.assert_array_equal(back[name], res[name])
    assert back.metrics["target_velocity_rmse"] == res.metrics["target_velocity_rmse"]


def test_the_estimated_turn_rate_keeps_a_circling_target_enclosed() -> None:
    """A target on a tight circle (0.3 m/s on 1.5 m: 0.2 rad/s), noise-free measurements:
    the leaders' Kalman turn rate converges on the true one, and the run with the
    estimates stays with the run on the true velocity and turn rate (measured mode).

    The turn rate enters the virtual target's velocity (12) as omega J R(theta) r_d:
    a leader without it drives the circle with a velocity error omega |r_d| = 0.04 m/s,
    which the law (gain k) turns into a lag of omega |r_d| / k = 0.027 m. The runs must
    stay within half of that, and C1 within a quarter of it of the measured run's.
    """
    sc = encircle.load_scenario("paper-sim-case1").replace(
        **{"sensor.covariance": 0.0, "filter.jerk_density": 1e-4, "duration": 16.0,
           "target": {"motion": "circle", "speed": 0.3, "radius": 1.5}}
    )  # fmt: skip
    rate = 0.3 / 1.5
    lag = rate * math.hypot(*sc.vehicles.offset) / float(np.min(sc.vehicles.gains))
    true = encircle.simulate(sc)
    est = encircle.simulate(sc.replace(**{"filter.target_velocity": "estimated"}))
    lead = make_plan(sc).leaders
    tail = est["est_omega"][0, -200:][:, lead]
    np.testing.assert_allclose(tail, rate, rtol=1e-3)
    gap = np.hypot(est["x"] - true["x"], est["y"] - true["y"]).max(axis=(0, 2))
    assert gap[-1] < 0.5 * lag, (gap[-1], lag)
    c1_est = est.metrics["final_max_abs_err_radius"]
    c1_true = true.metrics["final_max_abs_err_radius"]
    assert abs(c1_est - c1_true) < 0.25 * lag, (c1_est, c1_true, lag)
