"""The analysis toolkit: report contents, reference numbers, transfer function, predictions
checked against simulation, and the documented noise trade-off."""

from __future__ import annotations

import itertools
import json
from typing import Any

import numpy as np
import pytest

import encircle
from encircle.analysis import filter_noise_rms
from encircle.filters import FilterOperators

KEYS = (
    "leaders",
    "followers",
    "reachable",
    "laplacian_eigenvalues",
    "grounded_laplacian_eigenvalues",
    "filter_eigenvalues",
    "gershgorin_interval",
    "epsilon_bound",
    "convergence_rate",
    "sampled_spectral_radius",
    "max_stable_sample_period",
    "filter_euler_spectral_radius",
    "filter_euler_max_period",
    "filter_noise_rms",
    "warnings",
)


# ------------------------------------------------------------- report content
@pytest.mark.parametrize("preset", ["paper-sim-case1", "paper-sim-case2", "paper-experiment"])
def test_json_has_every_key_and_text_mentions_them(preset: str) -> None:
    a = encircle.analyze(preset)
    data = json.loads(a.to_json())
    for key in KEYS:
        assert key in data
        if key != "warnings":
            assert key in str(a), key
    assert str(a) == a.to_text()
    assert data == json.loads(json.dumps(a.to_dict()))


def test_reference_numbers_of_the_presets() -> None:
    exp = encircle.analyze("paper-experiment")
    assert exp.sampled_spectral_radius == pytest.approx(0.94, abs=0.005)
    assert exp.leaders == (1, 2, 3) and exp.followers == ()
    np.testing.assert_allclose(exp.filter_eigenvalues.real, [2.268, 3.0, 5.732], atol=1e-3)
    assert exp.gershgorin_interval == (2.0, 7.0)
    # |1 - T_s k_c lambda_min| with lambda_min = 4 - sqrt3, T_s = 0.2 s, k_c = 1.
    assert exp.filter_euler_spectral_radius == pytest.approx(0.2 * (1 + np.sqrt(3)))
    case1 = encircle.analyze("paper-sim-case1")
    # NOTES section 3: 6-ring, leaders {1, 2}, k = 1.5 -> unstable from about 0.066 s.
    assert case1.max_stable_sample_period == pytest.approx(0.0656, abs=5e-4)
    assert case1.sampled_spectral_radius > 1.0
    assert case1.leaders == (1, 2) and case1.followers == (3, 4, 5, 6)
    assert case1.epsilon_bound == pytest.approx(0.0085, abs=5e-5)
    assert case1.convergence_rate == 1.5
    assert case1.reachable
    assert case1.laplacian_eigenvalues is not None
    assert case1.laplacian_eigenvalues[0] == pytest.approx(0.0, abs=1e-12)
    assert "for sampled mode" in str(case1)


def test_ramp_target_nu_is_the_final_speed() -> None:
    a = encircle.analyze("paper-sim-case2")
    assert a.target_max_speed == pytest.approx(0.0012 * 50.0)


def test_directed_graph_gives_complex_eigenvalues_as_pairs_and_a_warning() -> None:
    sc = {
        "vehicles": {"count": 3},
        "graph": {"edges": [["target", 1], ["target", 2], ["target", 3], [1, 2], [2, 3], [3, 1]]},
    }
    a = encircle.analyze(sc)
    data = json.loads(a.to_json())
    pairs = data["filter_eigenvalues"]
    assert all(isinstance(p, list) and len(p) == 2 for p in pairs)
    assert max(abs(p[1]) for p in pairs) > 0.1
    assert any("no reverse edge" in w for w in data["warnings"])
    lam = np.array([complex(*p) for p in pairs])
    np.testing.assert_allclose(np.sort_complex(lam), np.sort_complex(a.filter_eigenvalues))


def test_unstable_sampled_setting_is_reported_not_raised() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(mode="sampled", sample_period=0.1)
    a = encircle.analyze(sc)
    assert any("sampled loop unstable" in w for w in a.warnings)
    assert any("Euler filter unstable" in w for w in a.warnings)
    assert "UNSTABLE" in str(a)


# ------------------------------------------------------- transfer function (36)
def test_transfer_function_poles_dc_gain_and_mimo_agree() -> None:
    import control as ct

    sc = encircle.load_scenario("paper-experiment")
    ops = FilterOperators(sc.network, 1.0)
    mimo = encircle.filter_transfer_function(sc)
    common = encircle.filter_transfer_function(sc, kind="common")
    assert mimo.ninputs == mimo.noutputs == 6
    assert common.ninputs == 1 and common.noutputs == 3
    np.testing.assert_allclose(np.sort(ct.poles(common).real), -np.sort(ops.eigenvalues.real)[::-1])
    np.testing.assert_allclose(np.asarray(ct.dcgain(common)).ravel(), 1.0)
    # H(jw) of (36) by hand at one frequency.
    w = 1.7
    f, g = ops.F.toarray(), ops.G.toarray()
    by_hand = np.linalg.solve(1j * w * np.eye(3) + f, g)  # k_c = 1
    resp = ct.frequency_response(mimo, [w], squeeze=False)
    h = np.asarray(resp.magnitude)[::2, ::2, 0] * np.exp(1j * np.asarray(resp.phase)[::2, ::2, 0])
    np.testing.assert_allclose(h, by_hand, rtol=1e-9)


def test_frequency_response_shapes_and_limits() -> None:
    fr = encircle.filter_frequency_response("paper-sim-case1")
    assert fr.leaders == (1, 2)
    assert fr.magnitude.shape == fr.phase.shape == fr.noise_gain.shape == (2, fr.omega.size)
    np.testing.assert_allclose(fr.magnitude[:, 0], 1.0, atol=1e-3)  # tracks at DC
    assert np.all(fr.magnitude[:, -1] < 0.05)  # rolls off
    # Two leaders on one edge: F^-1 G averages them, noise gain 1/sqrt2 at DC.
    np.testing.assert_allclose(fr.noise_gain[:, 0], 1 / np.sqrt(2), atol=1e-3)
    # k_c lambda_min = 10 rad/s sets the bandwidth's order.
    assert np.all((fr.bandwidth > 5.0) & (fr.bandwidth < 40.0))
    with pytest.raises(encircle.ScenarioError, match="omega"):
        encircle.filter_frequency_response("paper-sim-case1", np.array([-1.0, 1.0]))


def test_bandwidth_grows_with_gain() -> None:
    sc = encircle.load_scenario("paper-sim-case1")
    omega = np.logspace(-2, 3, 500)
    low = encircle.filter_frequency_response(sc, omega).bandwidth
    high = encircle.filter_frequency_response(sc.replace(**{"filter.gain": 20.0}), omega).bandwidth
    assert np.all(high > 3.0 * low)


# ------------------------------------------------ predictions vs simulation
def test_noise_rms_prediction_reference_single_leader() -> None:
    # One leader, no neighbours, step = period: x_{k+1} = a x_k + (1 - a) w_k with
    # a = exp(-k T); stationary variance (1 - a)/(1 + a) per unit noise variance.
    g = encircle.Graph.from_edges(2, [("target", 1), (1, 2)])
    ops = FilterOperators(g, 3.0)
    a = np.exp(-3.0 * 0.2)
    got = filter_noise_rms(ops, 0.01 * np.eye(2), 0.2, 0.2)
    np.testing.assert_allclose(got, np.sqrt((1 - a) / (1 + a) * 0.02))


def test_noise_rms_prediction_matches_measured() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(
        duration=40.0, dt=0.02, **{"target.speed": 0.0}
    )
    run = encircle.simulate_filter(sc, trials=60, seed=1)
    measured = float(np.sqrt(np.mean(run.rms(start=0.25) ** 2)))
    predicted = encircle.analyze(sc).filter_noise_rms
    assert predicted is not None
    # 60 trials x 30 s, correlation time ~0.2 s: the MSE's relative standard error is ~1 %.
    assert measured == pytest.approx(predicted, rel=0.05)


def _ring_near_formation(period: float) -> encircle.Scenario:
    """Case 1's graph and gains, sampled, starting 1 cm off the formation."""
    rng = np.random.default_rng(0)
    angles = 2 * np.pi * np.arange(6) / 6
    poses = [[2 * np.cos(a), 2 * np.sin(a), 0.0] for a in angles]  # r_vv = R_i + r_vobj
    poses = [
        [x + dx, y + dy, 0.0]
        for (x, y, _), (dx, dy) in zip(poses, 0.01 * rng.normal(size=(6, 2)), strict=True)
    ]
    return encircle.load_scenario("paper-sim-case1").replace(
        mode="sampled",
        sample_period=period,
        dt=period,
        duration=40.0,
        allow_unstable=True,
        **{
            "vehicles.initial_poses": poses,
            "vehicles.initial_region": None,
            "filter.enabled": False,
            "sensor.covariance": 0.0,
            "sensor.period": period,
        },
    )


def _tracking_error(res: encircle.Result) -> np.ndarray:
    ex = res["x_vv"][0] - res["R_x"][0] - res["x_vobj"][:, None]
    ey = res["y_vv"][0] - res["R_y"][0] - res["y_vobj"][:, None]
    return np.hypot(ex, ey).max(axis=1)


def test_max_stable_sample_period_agrees_with_simulation() -> None:
    sc = encircle.load_scenario("paper-sim-case1")
    limit = encircle.max_stable_sample_period(sc.network, sc.vehicles.gains)
    assert limit is not None
    below = _tracking_error(encircle.simulate(_ring_near_formation(0.85 * limit)))
    # rho = 0.985 per tick at 0.85x: decay ~ exp(-0.26 t), four decades in 40 s.
    assert below[-1] < 1e-3 * below[0]
    try:
        above = _tracking_error(encircle.simulate(_ring_near_formation(1.15 * limit)))
    except encircle.NumericalError:  # diverged to non-finite: also a divergence
        return
    # rho = 1.015 per tick at 1.15x: the linear model grows ~ exp(0.2 t). The real
    # unicycle loop grows from 1 cm to metres, then the large turn rates bend the
    # arcs and it settles into a large oscillation instead of going to infinity.
    assert above[-1] > 50 * above[0]
    assert above.max() > 1.0


# ------------------------------------------------------- filter in paper Case 1
def test_case1_with_filter_reaches_objectives_within_noise_errors() -> None:
    """C1-C3 with the filter on, W = 0.01 I.

    Bound: with equal gains and the leaders' estimate errors delta_j = x_j - r_obj,
    the tracking error obeys e' = -k e + k S delta with S = M^-1 diag(b) >= 0
    and S 1 = 1 (M 1 = b). So e_i is a low-pass (unit DC gain) of a convex
    combination of the delta_j, and |C1_i| <= ||e_i||: the mean |C1| over a
    window is at most about the largest leader RMS of delta there (Jensen),
    and |C2| <= 2 max ||e|| / xi. C3 has no bound of that form (the heading
    follows the direction of u_i, whose deviation from the target velocity,
    k ||S delta - e||, is comparable to the target speed): it is checked to
    be small and to scale with the noise amplitude.
    """
    sc = encircle.load_scenario("paper-sim-case1").replace(duration=30.0, dt=0.02)
    res = encircle.simulate(sc, trials=2)
    window = res.time >= 0.9 * res.time[-1]
    lead = np.asarray(sc.network.leaders) - 1
    dx = res["filter_x"][:, window][:, :, lead] - res["target_x"][None, window, None]
    dy = res["filter_y"][:, window][:, :, lead] - res["target_y"][None, window, None]
    delta = np.sqrt(np.mean(dx**2 + dy**2, axis=1)).max(axis=1)  # (trials,)
    m = res.trial_metrics
    assert np.all(m["final_max_abs_err_radius"] <= 1.25 * delta)
    assert np.all(m["final_max_abs_err_spacing"] <= 2 * 1.25 * delta / 2.0)
    assert np.all(m["final_max_abs_err_heading"] < 0.25)
    # The errors are of the order of the filter noise predicted by the analysis.
    predicted = encircle.analyze(sc).filter_noise_rms
    assert predicted is not None and 0.05 < predicted < 0.1
    assert np.all(m["filter_rmse"] < 1.5 * predicted)
    # A tenth of the noise amplitude: C3 shrinks (at least threefold).
    quiet = encircle.simulate(sc.replace(**{"sensor.covariance": 1e-4}), trials=2)
    assert np.all(quiet.trial_metrics["final_max_abs_err_heading"] * 3 < 0.25)
    assert quiet.metrics["final_max_abs_err_heading"] is not None
    assert 3 * quiet.metrics["final_max_abs_err_heading"] < m["final_max_abs_err_heading"].max()


def test_case1_noise_free_filter_error_is_the_lag_bound() -> None:
    # Noise-free, each leader's estimate error is at most eps + nu * T_p (held
    # samples, see test_filters), so the same convex-combination argument bounds C1.
    sc = encircle.load_scenario("paper-sim-case1").replace(
        duration=30.0, dt=0.02, **{"sensor.covariance": 0.0}
    )
    res = encircle.simulate(sc)
    a = encircle.analyze(sc)
    bound = a.epsilon_bound + 0.06 * sc.sensor.period
    assert res.metrics["final_max_abs_err_radius"] is not None
    assert res.metrics["final_max_abs_err_radius"] <= bound


# -------------------------------------------------- the documented trade-off
def _six_leaders(
    edges: list[list[int]], gain: float, cov: float, speed: float
) -> encircle.Scenario:
    return encircle.load_scenario(
        {
            "duration": 30.0,
            "dt": 0.02,
            "seed": 5,
            "vehicles": {"count": 6, "initial_poses": [[0.0, 0.0, 0.0]] * 6},
            "graph": {"edges": [["target", i] for i in range(1, 7)] + edges, "undirected": True},
            "target": {"motion": "line", "speed": speed},
            "filter": {"enabled": True, "gain": gain},
            "sensor": {"covariance": cov, "period": 0.2},
        }
    )


RING = [[i, i % 6 + 1] for i in range(1, 7)]
DENSITIES = {
    "path": [[i, i + 1] for i in range(1, 6)],
    "ring": RING,
    "ring+chords": [*RING, [1, 4], [2, 5], [3, 6]],
    "complete": [[i, j] for i in range(1, 7) for j in range(i + 1, 7)],
}


def _noise_rms(edges: list[list[int]], gain: float) -> float:
    # Stationary target: the error is the noise alone. Same seed and poses for
    # every graph, so all graphs see the same noise samples (common random numbers).
    run = encircle.simulate_filter(_six_leaders(edges, gain, 0.01, 0.0), trials=12)
    return float(np.sqrt(np.mean(run.rms(start=0.2) ** 2)))


def test_documented_tradeoff_gain_raises_noise_and_lowers_lag() -> None:
    """docs/consensus-filter.md: a larger k_c passes more noise and less lag."""
    gains = [0.5, 2.0, 10.0, 50.0]
    noise = [_noise_rms(DENSITIES["ring"], k) for k in gains]
    lag = [
        float(encircle.simulate_filter(_six_leaders(RING, k, 0.0, 0.06)).rms(0.5)[0]) for k in gains
    ]
    assert all(a < b for a, b in itertools.pairwise(noise))
    assert all(a > b for a, b in itertools.pairwise(lag))
    # The lag floor is the held sample's own lag, nu T_p / sqrt(3) (a sawtooth).
    assert lag[-1] == pytest.approx(0.06 * 0.2 / np.sqrt(3), rel=0.15)


def test_documented_tradeoff_density_helps_only_a_fast_filter() -> None:
    """docs/consensus-filter.md: at k_c = 10 the noise falls with density; at k_c = 1
    the complete graph is worse than ring + chords (density no longer helps)."""
    fast = [_noise_rms(e, 10.0) for e in DENSITIES.values()]
    assert all(a > b for a, b in itertools.pairwise(fast))
    slow = {name: _noise_rms(e, 1.0) for name, e in DENSITIES.items()}
    assert slow["complete"] > slow["ring+chords"]
    # The predictions behind the documented numbers agree with these measurements.
    for name, e in DENSITIES.items():
        sc = _six_leaders(e, 1.0, 0.01, 0.0)
        pred = encircle.analyze(sc).filter_noise_rms
        assert pred == pytest.approx(slow[name], rel=0.08)


def _ring(n: int, leaders: int, *, gain: float | list[float] = 1.5) -> encircle.Scenario:
    edges: list[list[Any]] = [["target", i] for i in range(1, n + 1, n // leaders)]
    edges += [[i, i % n + 1] for i in range(1, n + 1)]
    return encircle.load_scenario(
        {
            "mode": "sampled",
            "sample_period": 0.01,
            "vehicles": {"count": n, "gain": gain},
            "graph": {"edges": edges, "undirected": True},
        }
    )


def test_closed_form_margin_agrees_with_the_dense_computation_at_300(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from encircle import control

    sc = _ring(300, 30)
    g, k = sc.network, sc.vehicles.gains
    periods = (0.01, 0.05)  # stable and unstable
    closed = [control.sampled_spectral_radius(g, k, t) for t in periods]
    best = control.max_stable_sample_period(g, k)
    monkeypatch.setattr(control, "CLOSED_FORM_MIN", 10**9)  # the dense eigenvalue problems
    dense = [control.sampled_spectral_radius(g, k, t) for t in periods]
    np.testing.assert_allclose(closed, dense, rtol=1e-9)
    assert best is not None
    assert control.sampled_spectral_radius(g, k, 0.999 * best) < 1.0
    assert control.sampled_spectral_radius(g, k, 1.001 * best) > 1.0


def test_large_teams_get_the_spectra_extremes() -> None:
    from encircle.analysis import EIGENVALUE_LIST_LIMIT

    small, large = _ring(EIGENVALUE_LIST_LIMIT, 10), _ring(EIGENVALUE_LIST_LIMIT + 100, 10)
    listed = encircle.analyze(small)
    ranged = encircle.analyze(large).to_dict()
    assert listed.eigenvalue_ranges is None
    assert ranged["grounded_laplacian_eigenvalues"] is None
    low, high = ranged["eigenvalue_ranges"]["grounded_laplacian"]
    dense = np.linalg.eigvalsh(large.network.grounded_laplacian.toarray())
    np.testing.assert_allclose([low, high], [dense[0], dense[-1]], rtol=1e-8)
    assert ranged["eigenvalue_ranges"]["laplacian"] == [0.0, high]
