"""``encircle tune``: the analysis' space and verdicts, the seeded and resumable study, bad input.

Kept cheap: the optimum tests tune the analysis' filter radius (no simulation);
the study tests run 6 candidates of 2 short trials of the 3-robot experiment.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

pytest.importorskip("optuna")

import encircle
from encircle.cli import app
from encircle.control import tick_map
from encircle.errors import InputError
from encircle.scenario import load_scenario
from encircle.tune import outcome, space
from encircle.tune.search import settings_of


def _filter_matrix(edges: list[tuple[int, int]], m: int) -> np.ndarray:
    """F = I + 2 D - A of (35) for an undirected leader graph, built here from its edges."""
    a = np.zeros((m, m))
    for i, j in edges:
        a[i, j] = a[j, i] = 1.0
    return np.eye(m) + 2.0 * np.diag(a.sum(axis=1)) - a


def _all_leaders(kind: str, n: int = 6, period: float = 0.2) -> tuple[Any, float]:
    """Every vehicle a leader, vehicles joined as a ring or a line; and the expected k_c*."""
    pairs = [(i, i + 1) for i in range(n - 1)] + ([(n - 1, 0)] if kind == "ring" else [])
    edges: list[list[Any]] = [["target", i + 1] for i in range(n)]
    edges += [[i + 1, j + 1] for i, j in pairs]
    sc = load_scenario(
        {
            "mode": "sampled",
            "sample_period": period,
            "dt": 0.05,
            "duration": 4.0,
            "vehicles": {"count": n, "gain": 0.5},
            "graph": {"edges": edges, "undirected": True},
            "filter": {"enabled": True, "gain": 1.0},
        }
    )
    lam = np.linalg.eigvalsh(_filter_matrix(pairs, n))
    return sc, 2.0 / (period * (lam[0] + lam[-1]))


@pytest.mark.parametrize("kind", ["ring", "line"])
def test_tuned_filter_gain_lands_on_the_fastest_consensus_gain(kind: str, tmp_path: Path) -> None:
    sc, best_kc = _all_leaders(kind)
    sp = space.parse_params(sc, ["filter.gain"])
    label, point = space.seed_points(sc, sp)[0]
    assert label == "analytic"
    assert point["filter.gain"] == pytest.approx(best_kc, rel=1e-12)
    # Without the seed point, TPE on the analysis' radius alone finds it within 5 %.
    res = encircle.tune(
        sc, tmp_path / kind, params=["filter.gain"], objectives="filter_radius",
        budget=30, seeds=False, workers=0, progress=False, figures=False,
    )  # fmt: skip
    assert res.best.params["filter.gain"] == pytest.approx(best_kc, rel=0.05)
    # Its radius is near the optimum's, where the extreme modes have equal |1 - T_s k_c lambda|.
    assert res.best.values is not None
    lam = np.linalg.eigvalsh(
        sc.network.grounded_laplacian.toarray() * 0
        + _filter_matrix([(i, i + 1) for i in range(5)] + ([(5, 0)] if kind == "ring" else []), 6)
    )
    optimum = (lam[-1] - lam[0]) / (lam[-1] + lam[0])
    assert optimum <= res.best.values[0] <= optimum + 0.03
    assert res.study["done"].values.sum() == 0  # no simulation ran


# ------------------------------------------------------------------ the verdicts
@st.composite
def scenarios(draw: Any) -> tuple[Any, float]:
    n = draw(st.integers(3, 7))
    # A random undirected graph rooted at the target through at least one leader: a
    # spanning path in a random order keeps every vehicle reachable.
    order = draw(st.permutations(range(1, n + 1)))
    edges: list[list[Any]] = [["target", order[0]]]
    edges += [[order[i], order[i + 1]] for i in range(n - 1)]
    for i in range(1, n + 1):
        for j in range(i + 1, n + 1):
            if draw(st.booleans()) and [i, j] not in edges and [j, i] not in edges:
                edges.append([i, j])
    for i in range(1, n + 1):
        if i != order[0] and draw(st.booleans()):
            edges.append(["target", i])
    period = draw(st.sampled_from([0.05, 0.1, 0.2, 0.3, 0.5]))
    sc = load_scenario(
        {
            "mode": draw(st.sampled_from(["sampled", "sampled", "exact"])),
            "sample_period": period,
            "dt": 0.05,
            "duration": 20.0,
            "vehicles": {"count": n, "gain": draw(st.floats(0.05, 3.0))},
            "graph": {"edges": edges, "undirected": True},
            "filter": {"enabled": True, "gain": draw(st.floats(0.05, 5.0))},
        }
    )
    return sc, draw(st.sampled_from([0.02, 0.05, 0.2]))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=scenarios(), data=st.data())
def test_no_candidate_reported_feasible_breaks_the_margin(case: Any, data: Any) -> None:
    sc, margin = case
    keys = ["vehicles.gain", "filter.gain"] + (["sample_period"] if sc.mode == "sampled" else [])
    sp = space.parse_params(sc, keys, margin)
    leaders = sc.network.leader_subgraph()[1].toarray()
    fmat = np.eye(leaders.shape[0]) + 2 * np.diag(leaders.sum(axis=1)) - leaders
    lam = np.linalg.eigvalsh(fmat)
    for _ in range(6):
        values = {
            p.key: p.value(data.draw(st.floats(p.low, p.high) if not p.log else st.floats(math.log(p.low), math.log(p.high)).map(math.exp)))
            for p in sp.parameters
        }  # fmt: skip
        verdict = space.judge_values(sc, sp, values, margin)
        if not verdict.feasible:
            assert verdict.reason
            continue
        cand = verdict.scenario
        assert cand is not None
        if cand.mode == "exact":
            # The RK4 step's real stability limit, with the margin.
            assert cand.vehicles.gain * cand.dt <= (1 - margin) * 2.785293563405282 + 1e-9
            assert cand.filter.gain * lam[-1] * cand.dt <= (1 - margin) * 2.785293563405282 + 1e-9
            continue
        # The margin, checked against spectra computed here.
        rho = np.max(
            np.abs(
                np.linalg.eigvals(tick_map(cand.network, cand.vehicles.gains, cand.sample_period))
            )
        )
        assert rho <= 1 - margin + 1e-9
        frho = np.max(np.abs(1 - cand.sample_period * cand.filter.gain * lam))
        assert frho <= 1 - margin + 1e-9


def test_default_ranges_end_on_the_margin() -> None:
    sc = load_scenario("paper-experiment").replace(sample_period=0.3)
    sp = space.parse_params(sc, None)
    gain, kc = sp.parameters
    # Both ends of each default range meet the margin; just outside they do not.
    for p in (gain, kc):
        for x, ok in ((p.low, True), (p.high, True), (p.low * 0.99, False), (p.high * 1.01, False)):
            assert (
                space.judge_values(
                    sc, sp, {gain.key: 0.5 if p is kc else x, kc.key: 0.5 if p is gain else x}
                ).feasible
                is ok
            )


# ------------------------------------------------------------------ the study
def _small() -> Any:
    return load_scenario("paper-experiment").replace(sample_period=0.3, duration=6.0)


KW: dict[str, Any] = dict(
    trials=2, budget=6, batch=2, seed=3, workers=0, progress=False, figures=False
)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return encircle.tune(_small(), tmp_path_factory.mktemp("tune") / "a", **KW)


def _csv(res: Any) -> str:
    return (res.folder / outcome.STUDY_CSV).read_text()


def test_a_fixed_seed_gives_the_same_study(reference: Any, tmp_path: Path) -> None:
    again = encircle.tune(_small(), tmp_path / "b", **KW)
    assert _csv(again) == _csv(reference)
    assert again.validation == reference.validation
    labels = [c.label for c in reference.candidates]
    assert labels[:2] == ["analytic", "original"] and len(labels) == 6
    assert (reference.folder / outcome.BEST).is_file()
    # Infeasible candidates never ran; feasible ones ran their two trials.
    for c in reference.candidates:
        assert (c.metrics is None) == (c.state == "infeasible")
    best = load_scenario(reference.folder / outcome.BEST)
    assert best.filter.gain == reference.best.params["filter.gain"]


def test_an_interrupted_study_resumes_to_the_same_result(reference: Any, tmp_path: Path) -> None:
    seen = []

    def stop(done: int, total: int) -> None:
        seen.append(done)
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        encircle.tune(_small(), tmp_path / "c", **{**KW, "progress": stop})
    assert seen[-1] == 3
    resumed = encircle.tune(_small(), tmp_path / "c", **KW)
    assert _csv(resumed) == _csv(reference)
    # Other settings in the same folder are refused.
    with pytest.raises(InputError, match="different tune"):
        encircle.tune(_small(), tmp_path / "c", **{**KW, "seed": 4})


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("args", "words"),
    [
        (
            ["--params", "vehicles.gian"],
            "unknown parameter 'vehicles.gian'; did you mean 'vehicles.gain'",
        ),
        (["--params", "filter.gain=2:1"], "params.filter.gain: got the empty range 2:1"),
        (["--params", "filter.gain=50:80"], "every candidate of filter.gain 50:80 is infeasible"),
        (["--budget", "0"], "budget: got 0, expected a whole number from 1"),
        (["--objective", "filter_rmse:q2"], "expected worst, mean, median or qP"),
        (["--scheduler", "tcp://127.0.0.1:1"], "no Dask scheduler answered there"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], words: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    where = [] if "--scheduler" in args else ["-w", "0"]
    got = CliRunner().invoke(app, ["tune", "paper-experiment", "--out", str(out), *where, *args])
    assert got.exit_code == 2, got.output
    lines = [ln for ln in got.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], got.output
    assert not out.exists()


def test_settings_are_checked_before_anything_runs() -> None:
    with pytest.raises(InputError, match="sample_period"):
        settings_of("paper-sim-case1", params=["sample_period"])


def test_view_shows_the_study_as_a_sweep_of_candidates(reference: Any) -> None:
    pytest.importorskip("bokeh")
    from encircle.view.pages import page_of

    html, note = page_of(reference.folder)
    assert note == "view: tune study of 6 candidates"
    assert "<html" in html.lower() and "filter.gain=" in html


def test_a_tune_table_is_checked_key_by_key(tmp_path: Path) -> None:
    config = tmp_path / "tune.toml"
    config.write_text("[tune]\nbudgte = 4\n")
    got = CliRunner().invoke(
        app, ["tune", "paper-experiment", "--out", str(tmp_path / "o"), "--config", str(config)]
    )
    assert got.exit_code == 2
    assert "tune.budgte: unknown key; did you mean 'budget'" in got.output
    from encircle.tune.search import read_tune_table

    config.write_text(
        '[tune]\nbudget = 4\nparams = { "filter.gain" = [0.1, 1.0], "vehicles.gain" = {} }\n'
    )
    table = read_tune_table(config)
    assert table == {"budget": 4, "params": {"filter.gain": [0.1, 1.0], "vehicles.gain": None}}
    sp = space.parse_params(load_scenario("paper-experiment"), table["params"])
    assert (sp.parameters[0].low, sp.parameters[0].high) == (0.1, 1.0)


def test_aggregations_take_the_bad_side() -> None:
    from encircle.tune.objectives import Objective, parse_objectives

    v = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert Objective("filter_rmse").value(v, 50.0) == 5.0
    assert Objective("min_separation").value(v, 50.0) == 1.0  # its worst end is the minimum
    assert Objective("min_separation").maximize and not Objective("filter_rmse").maximize
    assert Objective("filter_rmse", "q0.75").value(v, 50.0) == 4.0
    assert Objective("min_separation", "q0.75").value(v, 50.0) == 2.0
    # A never-settled trial counts as the run's duration; a diverged one (NaN) is the worst.
    assert Objective("settling_time_radius").value(np.array([1.0, np.nan]), 50.0) == 50.0
    assert Objective("filter_rmse", "mean").value(np.array([1.0, np.nan]), 50.0) == math.inf
    assert [o.name for o in parse_objectives("filter_rmse:mean, control_effort")] == [
        "filter_rmse:mean",
        "control_effort:worst",
    ]


def test_control_effort_is_the_rms_of_the_virtual_input() -> None:
    from encircle.metrics import METRICS, control_effort

    rng = np.random.default_rng(1)
    ux, uy = rng.normal(size=(2, 3, 50, 4))
    ux[1, :, 2] = np.nan  # a vehicle absent is left out
    uy[1, :, 2] = np.nan
    got = control_effort(ux, uy)
    for t in range(3):
        keep = ~np.isnan(ux[t])
        assert got[t] == pytest.approx(np.sqrt(np.mean(ux[t][keep] ** 2 + uy[t][keep] ** 2)))
    assert METRICS["control_effort"].unit == "m/s"
