"""Measurement noise (32)-(33): validation of W, statistics of the draws, holding, seeding.

Statistical tests use a fixed seed and a false-alarm rate alpha = 1e-6 each:
with the stated seed they are deterministic, and a correct generator would
fail one of them for fewer than one seed in a million.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import encircle
from encircle.noise import covariance_matrix, draw_noise

ALPHA = 1e-6


def _whiten(w: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Map samples of N(0, W) (..., 2) to N(0, I) with the Cholesky factor of W."""
    chol = np.linalg.cholesky(cov)
    return np.linalg.solve(chol, w[..., None])[..., 0]


def _identity_covariance_test(z: np.ndarray) -> float:
    """p-value of H0: the rows of z (n, p) are iid N(0, I_p), known zero mean.

    Likelihood-ratio statistic n (tr S - log det S - p) with S = z^T z / n,
    asymptotically chi-square with p (p + 1) / 2 degrees of freedom.
    """
    n, p = z.shape
    s = z.T @ z / n
    stat = n * (np.trace(s) - np.linalg.slogdet(s)[1] - p)
    return float(stats.chi2.sf(stat, p * (p + 1) // 2))


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    ("value", "match"),
    [
        (-0.1, "expected a variance >= 0"),
        ([[0.01, 0.02], [0.0, 0.01]], "expected a symmetric matrix"),
        ([[0.01, 0.02], [0.02, 0.01]], "expected a positive semi-definite matrix"),
        ([[0.01, 0.0, 0.0], [0.0, 0.01, 0.0]], "expected a number or a 2x2 matrix"),
    ],
)
def test_bad_covariance_is_refused_naming_the_key(value: object, match: str) -> None:
    with pytest.raises(encircle.ScenarioError, match=match) as info:
        encircle.load_scenario({"sensor": {"covariance": value}})
    assert str(info.value).startswith("sensor.covariance")
    assert "\n" not in str(info.value)


def test_variance_means_scaled_identity_and_singular_psd_is_accepted() -> None:
    np.testing.assert_array_equal(covariance_matrix(0.01, "w"), 0.01 * np.eye(2))
    singular = [[0.01, 0.01], [0.01, 0.01]]
    sc = encircle.load_scenario({"sensor": {"covariance": singular}})
    np.testing.assert_array_equal(sc.covariance, singular)


def test_sensor_period_must_be_a_multiple_of_dt() -> None:
    with pytest.raises(encircle.ScenarioError, match=r"^sensor\.period: .*multiple of dt"):
        encircle.load_scenario({"dt": 0.01, "sensor": {"period": 0.015, "covariance": 0.01}})
    # An ideal sensor (no noise, no filter) is not sampled, so its period is not checked.
    encircle.load_scenario({"dt": 0.01, "sensor": {"period": 0.015}})


# ------------------------------------------------------------------ statistics
COV = np.array([[0.01, 0.004], [0.004, 0.02]])


def test_sample_covariance_matches_w_per_leader() -> None:
    w = draw_noise(np.random.default_rng(20240501), 20000, 4, COV)
    assert w.shape == (20000, 4, 2)
    for leader in range(4):
        z = _whiten(w[:, leader], COV)
        assert _identity_covariance_test(z) > ALPHA
        # Mean: n ||mean||^2 ~ chi2(2).
        assert stats.chi2.sf(z.shape[0] * np.sum(z.mean(axis=0) ** 2), 2) > ALPHA


def test_noise_independent_across_leaders_and_samples() -> None:
    """Joint test on the stacked 2m-vector (cross-covariances between leaders = 0)
    and on successive samples (lag-1 cross-covariance = 0)."""
    n, m = 20000, 4
    w = draw_noise(np.random.default_rng(777), n, m, COV)
    z = _whiten(w, COV).reshape(n, 2 * m)
    assert _identity_covariance_test(z) > ALPHA
    # Lag one: each entry of z_t z_{t+1}^T summed / sqrt(n) is ~ N(0, 1), 4 m^2 of them.
    lag = z[:-1].T @ z[1:] / np.sqrt(n - 1)
    assert stats.chi2.sf(np.sum(lag**2), (2 * m) ** 2) > ALPHA


def test_the_statistical_test_detects_wrong_covariance() -> None:
    # The same test rejects noise whose variance is 10 % too large.
    w = draw_noise(np.random.default_rng(20240501), 20000, 1, 1.1 * COV)
    assert _identity_covariance_test(_whiten(w[:, 0], COV)) < ALPHA
    # ... and correlated leaders.
    base = draw_noise(np.random.default_rng(5), 20000, 2, COV)
    mixed = base.copy()
    mixed[:, 1] = 0.8 * base[:, 0] + 0.6 * base[:, 1]
    z = _whiten(mixed, COV).reshape(20000, 4)
    assert _identity_covariance_test(z) < ALPHA


def test_singular_covariance_draws_lie_on_its_range() -> None:
    cov = np.array([[0.01, 0.01], [0.01, 0.01]])
    w = draw_noise(np.random.default_rng(1), 5000, 2, cov)
    np.testing.assert_allclose(w[..., 0], w[..., 1], atol=1e-12)
    # Along (1, 1)/sqrt2 the variance is 0.02: (n-1) s^2 / 0.02 ~ chi2(n - 1), two-sided.
    proj = (w[..., 0] + w[..., 1]).ravel() / np.sqrt(2)
    stat = np.sum(proj**2) / 0.02
    p = stats.chi2.cdf(stat, proj.size)
    assert ALPHA / 2 < p < 1 - ALPHA / 2


# --------------------------------------------------- noise inside a simulation
def _noisy_scenario() -> encircle.Scenario:
    return encircle.load_scenario("paper-sim-case1").replace(
        duration=20.0, dt=0.05, **{"sensor.covariance": COV.tolist(), "sensor.period": 0.1}
    )


def test_simulated_measurements_are_held_and_have_covariance_w() -> None:
    sc = _noisy_scenario()
    res = encircle.simulate(sc, trials=20, seed=4)
    lead = np.asarray(sc.network.leaders) - 1
    mx = res["meas_x"][:, :, lead]
    my = res["meas_y"][:, :, lead]
    # Held over the sensor period: records 2k and 2k + 1 (dt = 0.05, period 0.1) agree.
    np.testing.assert_array_equal(mx[:, 0:-1:2], mx[:, 1::2])
    # Samples at the sensor instants minus the truth, whitened.
    wx = mx[:, ::2] - res["target_x"][None, ::2, None]
    wy = my[:, ::2] - res["target_y"][None, ::2, None]
    w = np.stack([wx, wy], axis=-1)  # (trials, samples, m, 2)
    z = _whiten(w, COV).transpose(0, 1, 2, 3).reshape(-1, 2 * lead.size)
    assert _identity_covariance_test(z) > ALPHA


def test_noise_is_reproducible_and_independent_across_trials() -> None:
    sc = _noisy_scenario().replace(duration=2.0)
    a = encircle.simulate(sc, trials=3, seed=9)
    b = encircle.simulate(sc, trials=3, seed=9)
    np.testing.assert_array_equal(a["meas_x"], b["meas_x"])
    # Trial 2 alone equals trial 2 of the group.
    c = encircle.simulate(sc, trials=1, seed=9, first_trial=2)
    np.testing.assert_array_equal(c["meas_x"][0], a["meas_x"][2])
    lead = np.asarray(sc.network.leaders) - 1
    assert not np.allclose(a["meas_x"][0][:, lead], a["meas_x"][1][:, lead])
    other = encircle.simulate(sc, trials=1, seed=10)
    assert not np.allclose(other["meas_x"][0][:, lead], a["meas_x"][0][:, lead])


def test_noise_does_not_change_the_initial_poses() -> None:
    sc = _noisy_scenario().replace(duration=1.0)
    noisy = encircle.simulate(sc, seed=3)
    clean = encircle.simulate(sc.replace(**{"sensor.covariance": 0.0}), seed=3)
    np.testing.assert_array_equal(noisy["x"][0, 0], clean["x"][0, 0])


def test_filter_off_noise_free_leaders_see_the_true_target() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(
        duration=12.0, dt=0.02, **{"filter.enabled": False, "sensor.covariance": 0.0}
    )
    res = encircle.simulate(sc)
    # Continuous true target: exact convergence (the held samples would leave a lag).
    assert res.metrics["final_max_abs_err_radius"] < 1e-5


def test_filter_off_noisy_leaders_use_raw_measurements() -> None:
    base = encircle.load_scenario("paper-sim-case1").replace(
        duration=20.0, dt=0.02, **{"filter.enabled": False}
    )
    raw = encircle.simulate(base, trials=2)
    # The noise reaches the formation (noise-free, this run converges exactly).
    assert raw.metrics["final_max_abs_err_radius"] is not None
    assert raw.metrics["final_max_abs_err_radius"] > 0.005
    # The raw measurement error has RMS sqrt(tr W) = 0.141 m; the filter's
    # estimate (same seed, same samples) is closer to the truth.
    lead = np.asarray(base.network.leaders) - 1
    half = raw.time >= 10.0
    dx = raw["meas_x"][:, half][:, :, lead] - raw["target_x"][None, half, None]
    dy = raw["meas_y"][:, half][:, :, lead] - raw["target_y"][None, half, None]
    raw_rms = float(np.sqrt(np.mean(dx**2 + dy**2)))
    assert raw_rms == pytest.approx(np.sqrt(0.02), rel=0.15)
    filtered = encircle.simulate(base.replace(**{"filter.enabled": True}), trials=2)
    assert filtered.metrics["filter_rmse"] is not None
    assert filtered.metrics["filter_rmse"] < 0.7 * raw_rms
