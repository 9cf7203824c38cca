"""The plausibility checks of what an agent is told: no honest message ever fails.

Every state and observation of seeded simulated runs in sampled mode (the
runtime's arithmetic, to 1e-12) is put through the checks an agent applies:
random graphs, gains, seeds, noise, initial regions and changing teams
(schedules, link loss, joins and losses). Zero false positives is the property;
the attacks of the issue (positions at 1e5 m, inputs at 1e300, a filter state
that jumps) fail them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle import simulate
from encircle.plan import make_plan, time_grid
from encircle.runtime.plausible import Bounds, Plausibility
from encircle.scenario import Scenario
from strategies import rooted_edges
from test_runtime import CHANGING, EXPERIMENT, FIVE, JOIN

# Random directed graphs: the filter's guarantees need an undirected leader graph (warned).
pytestmark = pytest.mark.filterwarnings("ignore:graph.edges")


def _messages(sc: Scenario) -> tuple[Bounds, list[tuple[int, int, dict[str, Any], dict[str, Any]]]]:
    """The checks' bounds, and per tick and vehicle the state and observation bodies an
    honest run sends (from the simulator's record, which the runtime equals)."""
    res = simulate(sc)
    plan = make_plan(sc)
    grid = time_grid(sc)
    d = res.data
    out = []
    leaders = set(plan.leaders.tolist())
    for k in range(grid.n_steps // grid.sub + 1):
        s = k * grid.sub
        prev = max(k - 1, 0) * grid.sub
        for i in range(plan.n):
            pose = [d["x"][0, s, i], d["y"][0, s, i], d["theta"][0, s, i]]
            if not np.isfinite(pose).all():
                continue  # not on the field
            state: dict[str, Any] = {
                "r_vv": [d["x_vv"][0, s, i], d["y_vv"][0, s, i]],
                "R": [d["R_x"][0, s, i], d["R_y"][0, s, i]],
                "u": [d["u_x"][0, prev, i], d["u_y"][0, prev, i]] if k else [0.0, 0.0],
            }
            obs: dict[str, Any] = {"pose": pose}
            if i in leaders:
                meas = [d["meas_x"][0, s, i], d["meas_y"][0, s, i]]
                state["meas"] = obs["meas"] = meas
                if plan.filter_on:
                    state["xc"] = [d["filter_x"][0, s, i], d["filter_y"][0, s, i]]
            out.append((k, i + 1, state, obs))
    return Bounds.from_plan(plan, 100.0, 100.0), out


def _false_positives(sc: Scenario) -> list[str]:
    bounds, msgs = _messages(sc)
    at = Plausibility(bounds)  # one receiver hearing every vehicle
    own = {i: Plausibility(bounds) for i in range(1, sc.vehicles.count + 1)}
    bad = []
    for k, i, state, obs in msgs:
        for why in (at.state(i, k, state), own[i].obs(k, obs)):
            if why is not None:
                bad.append(f"tick {k} vehicle {i}: {why}")
    return bad


@settings(max_examples=25, deadline=None)
@given(
    graph=rooted_edges(2, 6),
    seed=st.integers(0, 2**31 - 1),
    gain=st.floats(0.1, 1.0),
    cov=st.sampled_from([0.0, 0.0024, 0.05]),
    filt=st.booleans(),
    corner=st.floats(0.5, 6.0),
)
def test_no_honest_message_of_a_random_run_is_implausible(
    graph: tuple[int, list[list[Any]]], seed: int, gain: float, cov: float, filt: bool,
    corner: float,
) -> None:  # fmt: skip
    n, edges = graph
    sc = FIVE.replace(
        **{
            "name": "random", "seed": seed, "duration": 6.0, "vehicles.count": n,
            "vehicles.gain": gain, "graph": {"edges": edges}, "filter.enabled": filt,
            "sensor.covariance": cov, "allow_unstable": True,
            "vehicles.initial_region": {"x": [-corner, corner], "y": [-corner, 0.0]},
        }
    )  # fmt: skip
    assert _false_positives(sc) == []


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), which=st.sampled_from(["experiment", "changing", "join"]))
def test_no_honest_message_of_the_teams_is_implausible(seed: int, which: str) -> None:
    """The paper's experiment, and changing teams (a schedule, 30 % link loss and a lost
    vehicle; a join with re-spacing and a loss), noise on, over seeds."""
    sc = {"experiment": EXPERIMENT, "changing": CHANGING, "join": JOIN}[which]
    assert _false_positives(sc.replace(seed=seed)) == []


def test_the_attacks_are_implausible() -> None:
    """What a stolen key sent in the issue: positions at 1e5 m, inputs at 1e300, a filter
    state that jumps within the arena, a measurement far from the target."""
    bounds, msgs = _messages(EXPERIMENT)
    k, i, state, _ = next(m for m in msgs if m[0] == 20 and m[1] == 2)
    first = next(m for m in msgs if m[0] == 19 and m[1] == 2)[2]
    attacks = {
        "arena": {**state, "r_vv": [1e5, 1e5]},
        "arena ": {**state, "xc": [1e5, 0.0], "meas": [1e5, 0.0]},
        "u ": {**state, "u": [1e300, 0.0]},
        "circle": {**state, "R": [5.0, 0.0]},
        "moved": {**state, "r_vv": [state["r_vv"][0] + 30.0, state["r_vv"][1]]},
        "target": {**state, "meas": [state["meas"][0] + 3.0, state["meas"][1]]},
    }
    for what, body in attacks.items():
        check = Plausibility(bounds)
        assert check.state(i, k - 1, first) is None
        why = check.state(i, k, body)
        assert why is not None, what
    check = Plausibility(bounds)
    assert check.state(i, k - 1, first) is None and check.state(i, k, state) is None
