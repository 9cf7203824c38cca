"""Closed-loop properties of the simulator: the mathematics of NOTES sections 1-3."""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import encircle
from encircle import TARGET, NumericalError, UnstableSettingError
from strategies import rooted_edges

RING6 = [[TARGET, 1], [TARGET, 2]] + [[i, i % 6 + 1] for i in range(1, 7)]


def _error_norm(r: encircle.Result) -> np.ndarray:
    ex = r["x_vv"][0] - r["R_x"][0] - r["x_vobj"][:, None]
    ey = r["y_vv"][0] - r["R_y"][0] - r["y_vobj"][:, None]
    return np.sqrt((ex**2 + ey**2).sum(axis=1))


# ------------------------------------------------------------------ exponential decay
@settings(max_examples=20)
@given(
    rooted_edges(max_n=6),
    st.floats(0.5, 3.0),
    st.sampled_from(["line", "circle"]),
    st.floats(-0.3, 0.3),
    st.booleans(),
    st.integers(0, 1000),
)
def test_exact_mode_error_decays_at_rate_k(
    case: tuple[int, list], k: float, motion: str, beta: float, undirected: bool, seed: int
) -> None:
    n, edges = case
    if undirected:  # [a, b] and [b, a] would be the same undirected edge twice
        seen: set[tuple[Any, Any]] = set()
        kept = []
        for a, b in edges:
            if (b, a) not in seen:
                kept.append([a, b])
                seen.add((a, b))
        edges = kept
    target: dict[str, Any] = {"motion": motion, "speed": 0.3}
    if motion == "circle":
        target.update(radius=2.0, center=[1.0, 0.0])
    sc = encircle.load_scenario(
        {
            "duration": 4.0,
            "dt": 0.01,
            "seed": seed,
            "vehicles": {"count": n, "gain": k, "offset": [0.25, beta]},
            "target": target,
            "graph": {"edges": edges, "undirected": undirected},
        }
    )
    r = encircle.simulate(sc)
    err = _error_norm(r)
    t = r.time
    window = (t > 0.2) & (err > 1e-9) & (err < 0.9 * err[0] + 1e-300)
    assert window.sum() > 50
    slope = np.polyfit(t[window], np.log(err[window]), 1)[0]
    assert slope == pytest.approx(-k, rel=0.01)


def test_heading_converges_at_rate_v_over_alpha() -> None:
    """On the formation, the heading error obeys tan(d/2) = tan(d0/2) exp(-(v/alpha) t)."""
    alpha, v, xi = 0.2, 0.3, 2.0
    n = 4
    ang = 2 * np.pi * np.arange(n) / n
    d0 = np.array([0.5, -1.0, 2.0, -2.5])
    poses = []
    for i in range(n):
        th = d0[i]
        # r_vv = r_vobj(0) + R_i exactly: r = r_vobj + R_i - Rot(theta) r_d, r_vobj = [alpha, 0].
        rvv = np.array([alpha, 0.0]) + xi * np.array([np.cos(ang[i]), np.sin(ang[i])])
        poses.append([*(rvv - alpha * np.array([np.cos(th), np.sin(th)])), th])
    r = encircle.simulate(
        {
            "duration": 20.0,
            "dt": 0.01,
            "vehicles": {"count": n, "offset": [alpha, 0.0], "initial_poses": poses},
            "formation": {"radius": xi},
            "target": {"motion": "line", "speed": v},
            "graph": {"edges": [[TARGET, 1], [1, 2], [2, 3], [3, 4]]},
        }
    )
    t = r.time[:, None]
    expected = 2 * np.arctan(np.tan(d0 / 2) * np.exp(-(v / alpha) * t))
    np.testing.assert_allclose(r["err_heading"][0], expected, atol=1e-7)


# ------------------------------------------------------------------ integrator order
def test_rk4_is_fourth_order() -> None:
    base = {
        "duration": 3.0,
        "seed": 4,
        "vehicles": {"count": 4, "gain": 1.2, "offset": [0.3, 0.1]},
        "target": {"motion": "circle", "radius": 1.5, "speed": 0.5},
        "graph": {"edges": [[TARGET, 1], [1, 2], [2, 3], [3, 4], [4, 1]]},
    }

    def final(dt: float) -> np.ndarray:
        r = encircle.simulate({**base, "dt": dt})
        return np.concatenate([r["x"][0, -1], r["y"][0, -1], r["theta"][0, -1]])

    ref = final(0.00125)
    errs = [np.abs(final(dt) - ref).max() for dt in (0.04, 0.02, 0.01)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.6) and np.all(orders < 4.4), orders


# ------------------------------------------------------------------ sampled mode
def _experiment(**updates: Any) -> encircle.Scenario:
    return encircle.load_scenario("paper-experiment").replace(
        **{"filter.enabled": False, "sensor.covariance": 0.0, **updates}
    )


def test_sampled_experiment_converges() -> None:
    r = encircle.simulate(_experiment())
    assert r.metrics["final_max_abs_err_radius"] < 1e-3
    assert r.metrics["final_max_abs_err_spacing"] < 1e-3
    # The command is held between ticks: piecewise constant over each 0.2 s.
    v = r["v"][0, :, 0]
    assert np.all(v[1:10] == v[0]) and v[10] != v[0]


def _ring(period: float, dt: float, **extra: Any) -> dict[str, Any]:
    return {
        "duration": 50.0,
        "dt": dt,
        "mode": "sampled",
        "sample_period": period,
        "seed": 2,
        "vehicles": {"count": 6, "gain": 1.5, "offset": [0.2, 0.0]},
        "target": {"motion": "line", "speed": 0.06},
        "graph": {"edges": RING6, "undirected": True},
        **extra,
    }


def test_unstable_sampled_setting_is_refused_with_limit() -> None:
    with pytest.raises(UnstableSettingError, match=r"0\.0655\d s") as info:
        encircle.simulate(_ring(0.2, 0.01))
    assert info.value.max_stable_period == pytest.approx(0.06556, abs=1e-4)
    assert "sample_period" in str(info.value) and "allow_unstable" in str(info.value)


def _formation_poses(n: int, xi: float, alpha: float, perturb: float, seed: int) -> list:
    """Poses with every virtual vehicle on its place of (16) up to ``perturb`` metres."""
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * np.arange(n) / n
    rvv = np.array([alpha, 0.0]) + xi * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    rvv += perturb * rng.standard_normal((n, 2))
    return [[x - alpha, y, 0.0] for x, y in rvv]


def test_stability_limit_agrees_with_simulation() -> None:
    """Near the formation the error decays just below the limit and grows just above it."""
    poses = _formation_poses(6, 2.0, 0.2, 0.01, seed=5)
    limit = encircle.max_stable_sample_period(
        encircle.load_scenario(_ring(0.05, 0.005)).network, 1.5
    )
    assert limit is not None
    below, above = 0.055, 0.075  # 0.84 and 1.14 times the limit, multiples of dt
    assert below < limit < above
    runs = {}
    for period in (below, above):
        sc = _ring(period, 0.005, duration=40.0, allow_unstable=True)
        sc["vehicles"] = {**sc["vehicles"], "initial_poses": poses}
        runs[period] = _error_norm(encircle.simulate(sc))
    assert runs[below][-1] < 1e-3 * runs[below][0]
    assert runs[above][-1] > 100 * runs[above][0]
    # From the paper's far start the unstable loop never settles: it keeps oscillating.
    far = encircle.simulate(_ring(above, 0.005, allow_unstable=True))
    assert np.min(_error_norm(far)[-2000:]) > 0.5


# ------------------------------------------------------------------ determinism
def test_same_seed_same_numbers() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(duration=3.0)
    a = encircle.simulate(sc, trials=2, seed=7)
    b = encircle.simulate(sc, trials=2, seed=7)
    c = encircle.simulate(sc, trials=2, seed=8)
    for name in ("x", "y", "theta", "meas_x", "filter_y"):
        np.testing.assert_array_equal(a[name], b[name])
    assert not np.array_equal(a["x"], c["x"])
    # Trial 1 run alone equals trial 1 of the pair.
    alone = encircle.simulate(sc, trials=1, seed=7, first_trial=1)
    np.testing.assert_array_equal(alone["x"][0], a["x"][1])


# ------------------------------------------------------------------ failures
def test_numerical_failure_names_time_and_vehicle_and_keeps_partial() -> None:
    def broken(t: float) -> tuple[tuple[float, float], tuple[float, float]]:
        # A user model that returns NaN from t = 2 s on.
        bad = float("nan") if t >= 2.0 else 0.0
        return (0.1 * t + bad, 0.0), (0.1, 0.0)

    with pytest.raises(NumericalError, match=r"at t = 2 s: vehicle 1 ") as info:
        encircle.simulate({"duration": 5.0}, target=encircle.CallableTarget(broken))
    exc = info.value
    assert exc.vehicle == 1 and exc.time == pytest.approx(2.0)
    partial = exc.result
    assert not partial.complete
    assert partial.time[-1] <= exc.time
    assert np.isfinite(partial["x"]).all()


def test_result_to_xarray() -> None:
    r = encircle.simulate({"duration": 1.0, "vehicles": {"count": 3}}, trials=2)
    ds = r.to_xarray()
    assert ds["x"].dims == ("trial", "time", "vehicle")
    assert list(ds["vehicle"].values) == [1, 2, 3]
    assert ds["err_radius"].attrs["units"] == "m"
    assert ds["target_x"].dims == ("time",)
    single = encircle.simulate({"duration": 1.0, "vehicles": {"count": 3}}).to_xarray()
    assert single["x"].dims == ("time", "vehicle")


# ------------------------------------------------------------------ the kept set-up
def _signals(r: encircle.Result) -> dict[str, np.ndarray]:
    return {name: np.array(r.data[name]) for name in r.data}


def test_the_kept_setup_gives_each_seed_its_own_numbers() -> None:
    sim_module = importlib.import_module("encircle.simulate")

    sc = encircle.load_scenario("paper-sim-case1").replace(duration=3.0)
    a = encircle.simulate(sc, seed=1)
    b = encircle.simulate(sc, seed=2)
    a2 = encircle.simulate(sc, seed=1)
    pair = encircle.simulate(sc, seed=2, trials=2)
    assert b.setup is a.setup and pair.setup is a.setup  # served from the kept set-up
    for name, values in _signals(a).items():
        np.testing.assert_array_equal(a2.data[name], values, err_msg=name)
    assert not np.array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(pair["x"][0], b["x"][0])
    assert not np.array_equal(pair["x"][1], b["x"][0])
    # The same runs with nothing kept: a fresh scenario object and an empty cache.
    sim_module._CACHE.clear()
    fresh = encircle.simulate(sc.replace(), seed=2)
    assert fresh.setup is not a.setup
    for name, values in _signals(b).items():
        np.testing.assert_array_equal(fresh.data[name], values, err_msg=name)
    metrics = encircle.simulate(sc, seed=2, trials=2, record="metrics")
    sim_module._CACHE.clear()
    metrics_fresh = encircle.simulate(sc.replace(), seed=2, trials=2, record="metrics")
    for name, values in metrics.trial_metrics.items():
        np.testing.assert_array_equal(metrics_fresh.trial_metrics[name], values, err_msg=name)


def test_a_scenario_built_for_each_call_is_found_by_its_fields() -> None:
    by_name = [encircle.simulate("paper-sim-case1", seed=s) for s in (5, 5, 6)]
    assert by_name[1].setup is by_name[0].setup and by_name[2].setup is by_name[0].setup
    assert by_name[1].setup.plan.scenario is by_name[1].scenario  # the analysis reuses it
    np.testing.assert_array_equal(by_name[1]["x"], by_name[0]["x"])
    assert not np.array_equal(by_name[2]["x"], by_name[0]["x"])
    mapping = encircle.load_scenario("paper-sim-case1").to_dict()
    assert encircle.simulate(mapping, seed=5).setup is by_name[0].setup
    mapping["vehicles"]["gain"] = 2.5
    other = encircle.simulate(mapping, seed=5)
    assert other.setup is not by_name[0].setup
    assert other.setup.plan.scenario.vehicles.gain == 2.5


def test_a_replaced_scenario_gets_its_own_setup() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(duration=3.0)
    base = encircle.simulate(sc, seed=4)
    faster = sc.replace(**{"vehicles.gain": 3.0})
    moved = sc.replace(**{"target.speed": 0.2})
    for other in (faster, moved):
        r = encircle.simulate(other, seed=4)
        assert r.setup is not base.setup and r.setup.plan.scenario is other
        assert not np.array_equal(r["x"], base["x"])
    np.testing.assert_array_equal(encircle.simulate(moved, seed=4)["target_x"], 0.2 * base.time)


def test_results_of_one_scenario_share_no_writable_array() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(duration=2.0)
    a = encircle.simulate(sc)
    before = _signals(a)
    for arr in (*a.data.values(), a.time):
        arr[...] = 1e9  # a caller's in-place edit of its own result
    b = encircle.simulate(sc)
    assert b.setup is a.setup
    for name, values in before.items():
        np.testing.assert_array_equal(b.data[name], values, err_msg=name)
    np.testing.assert_array_equal(b.time, 0.01 * np.arange(201))
    plan = b.setup.plan
    for arr in (plan.r_fixed, plan.law.gains, plan.formation.angles, plan.leaders):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 0.0


def test_the_kept_setups_are_bounded() -> None:
    sim_module = importlib.import_module("encircle.simulate")
    sim_module._CACHE.clear()
    scenarios = [
        encircle.load_scenario("paper-sim-case1").replace(duration=0.5, seed=s)
        for s in range(sim_module.SETUP_CACHE_SIZE + 2)
    ]
    first = [encircle.simulate(sc).setup for sc in scenarios]
    assert len(sim_module._CACHE) == sim_module.SETUP_CACHE_SIZE
    # The last ones used are kept, the first two dropped.
    kept = [sim_module._CACHE.get(sc) for sc in scenarios]
    assert [k is not None for k in kept] == [False, False] + [True] * (len(scenarios) - 2)
    assert encircle.simulate(scenarios[-1]).setup is first[-1]
    assert encircle.simulate(scenarios[0]).setup is not first[0]
    big = encircle.load_scenario(
        {"duration": 0.2, "mode": "sampled", "sample_period": 0.1, "allow_unstable": True,
         "vehicles": {"count": sim_module.SETUP_CACHE_MAX_VEHICLES + 1}}
    )  # fmt: skip
    assert encircle.simulate(big, record="metrics").setup is not None
    assert sim_module._CACHE.get(big) is None


def test_a_directed_leader_graph_warns_on_every_call() -> None:
    sc = encircle.load_scenario(
        {
            "duration": 0.5,
            "vehicles": {"count": 3},
            "graph": {"edges": [[TARGET, 1], [TARGET, 2], [1, 2], [2, 3]], "undirected": False},
            "filter": {"enabled": True},
        }
    )
    for _ in range(2):
        with pytest.warns(encircle.EncircleWarning, match=r"leader edge \[1, 2\]"):
            encircle.simulate(sc)


# ------------------------------------------------------------------ renumbered teams
def _big(n: int, steps: int, **updates: Any) -> encircle.Scenario:
    from benchmarks.run import p3_scenario

    return p3_scenario("sampled", n).replace(duration=steps * 0.1, **updates)


def _plain(sc: encircle.Scenario, monkeypatch: pytest.MonkeyPatch, **kw: Any) -> encircle.Result:
    from encircle.kernels import build

    with monkeypatch.context() as m:
        m.setattr(build, "RENUMBER_MIN", 10**9)
        r = encircle.simulate(sc.replace(), **kw)  # a fresh object: nothing kept
    assert r.setup is not None
    return r


def test_a_renumbered_team_gives_the_numbers_of_the_plain_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sim_module = importlib.import_module("encircle.simulate")

    sc = _big(3000, 30)
    r = encircle.simulate(sc, seed=3)
    order = sim_module._CACHE.get(sc).order  # type: ignore[union-attr]
    assert order is not None and not np.array_equal(order, np.arange(3000))
    plain = _plain(sc, monkeypatch, seed=3)
    assert sim_module._CACHE.get(sc).order is order  # type: ignore[union-attr]
    for name, values in _signals(plain).items():
        np.testing.assert_array_equal(r.data[name], values, err_msg=name)
    every = encircle.simulate(sc, seed=3, trials=2, record=3, schedule="trials")
    every_plain = _plain(sc, monkeypatch, seed=3, trials=2, record=3, schedule="trials")
    for name, values in _signals(every_plain).items():
        np.testing.assert_array_equal(every.data[name], values, err_msg=name)
    # Scenario numbering: each vehicle starts at the pose drawn for it.
    from encircle.plan import initial_state, trial_rng

    state = initial_state(plain.setup.plan, [trial_rng(3, 0)])
    np.testing.assert_array_equal(r["x"][0, 0], state[0, :, 0])


def test_only_large_sampled_fixed_teams_without_the_safety_filter_are_renumbered() -> None:
    from encircle.kernels import build
    from encircle.plan import make_plan

    sc = _big(3000, 2)
    assert build.renumbering(make_plan(sc), exact=False) is not None
    assert build.renumbering(make_plan(sc), exact=True) is None
    for other in (
        sc.replace(**{"vehicles.count": build.RENUMBER_MIN - 1, "graph.edges": None}),
        sc.replace(
            **{"safety.enabled": True, "safety.body_metrics": True, "formation.radius": 2e4}
        ),
        sc.replace(**{"graph.link_loss": 0.1}),
    ):
        assert build.renumbering(make_plan(other), exact=False) is None
    # A ring is numbered well already: its order is kept.
    ring = sc.replace(**{"graph.edges": None})
    assert build.renumbering(make_plan(ring), exact=False) is None


def test_a_renumbered_team_gives_the_metrics_of_the_plain_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # With the body metrics on, on a circle large enough that few bodies overlap.
    sc = _big(3000, 60, **{"safety.body_metrics": True, "formation.radius": 300.0})
    r = encircle.simulate(sc, trials=2, record="metrics")
    plain = _plain(sc, monkeypatch, trials=2, record="metrics")
    for name, values in plain.trial_metrics.items():
        np.testing.assert_array_equal(r.trial_metrics[name], values, err_msg=name)
    for name, values in plain.error_quantiles.items():
        np.testing.assert_array_equal(r.error_quantiles[name], values, err_msg=name)
    assert np.isfinite(r.trial_metrics["final_max_abs_err_spacing"]).all()


def test_a_renumbered_team_names_the_failing_vehicle_in_its_numbering() -> None:
    sim_module = importlib.import_module("encircle.simulate")

    n = 3000
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-50, 50, (n, 2)), np.zeros(n)])
    poses[1233, 0] = 2e8  # vehicle 1234 starts beyond the divergence limit
    sc = _big(n, 5, **{"vehicles.initial_poses": poses.tolist(), "vehicles.initial_region": None})
    with pytest.raises(NumericalError, match="vehicle 1234 ") as info:
        encircle.simulate(sc)
    assert info.value.vehicle == 1234
    assert sim_module._CACHE.get(sc).order is not None  # type: ignore[union-attr]
    partial = info.value.result
    assert partial["x"][0, 0, 1233] == 2e8
