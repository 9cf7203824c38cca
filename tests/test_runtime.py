"""The decentralized runtime: per-vehicle law, agents and world, faults, bad messages.

In-process tests drive the real Agent and World state machines on an
in-memory bus with a virtual clock (fast, deterministic); end-to-end tests
launch the world and one process per vehicle over Zenoh on loopback.
"""

from __future__ import annotations

import importlib.util
import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp

from encircle import ScenarioError, load_scenario, simulate
from encircle.control import LawOperators, enclosing_rhs, sampled_input, vehicle_sampled_input
from encircle.filters import FilterOperators, filter_rhs, leader_filter_rhs
from encircle.graph import Graph
from encircle.runtime import (
    Agent,
    Faults,
    FaultyTransport,
    Kill,
    LocalBus,
    Message,
    NodeIO,
    Rejected,
    RuntimeConfig,
    World,
    decode,
    encode,
    launch,
)
from encircle.runtime.keys import Keyring, identity
from encircle.runtime.messages import REJECT_REASONS, key
from encircle.runtime.transport import fault_rng
from encircle.scenario import Scenario, load_preset

# --------------------------------------------------------------------- scenarios
EXPERIMENT = load_preset("paper-experiment").replace(duration=10.0)

#: Five vehicles, leaders {1, 2}, followers 3-5 on an undirected ring, filter and noise on,
#: an offset with beta != 0.
FIVE = load_scenario(
    {
        "name": "five",
        "duration": 8.0,
        "dt": 0.02,
        "mode": "sampled",
        "sample_period": 0.1,
        "seed": 7,
        "vehicles": {"count": 5, "gain": 0.8, "offset": [0.2, 0.05]},
        "formation": {"radius": 1.5},
        "graph": {
            "edges": [["target", 1], ["target", 2], [1, 2], [2, 3], [3, 4], [4, 5], [1, 5]],
            "undirected": True,
        },
        "filter": {"enabled": True, "gain": 2.0},
        "sensor": {"covariance": 0.01, "period": 0.2},
    }
)

#: FIVE with the safety filter on, started close together: the filter acts (it changes
#: the inputs by metres per second); agents filter from the world's proximity reports.
SAFE_FIVE = FIVE.replace(
    **{"safety.enabled": True, "vehicles.initial_region": {"x": [-2.0, 0.0], "y": [-1.5, 1.5]}}
)

#: The same, with each leader's own Kalman estimates of the target's velocity, heading and
#: turn rate (filter.target_velocity = "estimated").
EXPERIMENT_EST = EXPERIMENT.replace(**{"filter.target_velocity": "estimated"})
FIVE_EST = FIVE.replace(**{"filter.target_velocity": "estimated"})

#: A changing team on six vehicles (leaders 1, 2; filter and noise on): a graph switch at
#: 4 s (the edge 1-2 replaced by 1-3), every link, the leaders' views of the target
#: included, down at 30 % of the ticks, and follower 4 lost at 6.05 s (between two ticks).
CHANGING = FIVE.replace(
    **{
        "name": "changing",
        "duration": 10.0,
        "seed": 5,
        "vehicles.count": 6,
        "graph": {
            "edges": [["target", 1], ["target", 2], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6],
                      [6, 1]],
            "undirected": True,
            "schedule": [
                {"time": 4.0, "edges": [["target", 1], ["target", 2], [1, 3], [2, 3], [3, 4],
                                        [4, 5], [5, 6], [6, 1]]},
            ],
            "link_loss": 0.3,
            "stale_ticks": 3,
        },
        "events": [{"time": 6.05, "kind": "lose", "vehicle": 4}],
    }
)  # fmt: skip

#: Five vehicles, then a sixth joins at 3 s between 5 and 1, the angles re-spaced (fast, so
#: that the move ends within the run), every link down at 20 % of the ticks; then vehicle
#: 3 is lost at 7 s and the five re-space again.
JOIN = FIVE.replace(
    **{
        "name": "join",
        "duration": 12.0,
        "seed": 9,
        "vehicles.count": 6,
        "formation.respace": True,
        "formation.respace_rate": 0.4,
        "graph.link_loss": 0.2,
        "events": [
            {"time": 3.0, "kind": "join", "vehicle": 6, "pose": [0.5, -2.0, 1.0],
             "edges": [[5, 6], [6, 1]]},
            {"time": 7.0, "kind": "lose", "vehicle": 3},
        ],
    }
)  # fmt: skip

#: What the runtime does not run of a changing team (a CHANGING with these changes), and the
#: key its one-line refusal names.
UNSUPPORTED: list[tuple[dict[str, Any], str]] = [
    ({"mode": "exact", "graph.link_loss": None, "graph.link_up_time": 5.0,
      "graph.link_down_time": 1.0}, "mode"),
    ({"filter.target_velocity": "estimated"}, "filter.target_velocity"),
]  # fmt: skip

#: JOIN with the safety filter on, started close together: the filter acts, and the absent
#: vehicle (waiting to join, then lost) is a body the others avoid.
SAFE_JOIN = JOIN.replace(
    **{"safety.enabled": True, "vehicles.initial_region": {"x": [-2.0, 0.0], "y": [-1.5, 1.5]}}
)

STATE_VARS = ("x", "y", "theta", "v", "omega", "u_x", "u_y", "filter_x", "filter_y", "meas_x")


def assert_same_run(got: Any, ref: Any, atol: float) -> None:
    """Equal time grids and every recorded variable equal to ``atol`` (NaN where NaN)."""
    np.testing.assert_array_equal(got.time, ref.time)
    for name in STATE_VARS:
        np.testing.assert_allclose(got.data[name], ref.data[name], rtol=0, atol=atol, err_msg=name)


# ------------------------------------------------------ one row == the stacked law
def test_vehicle_law_stacks_to_the_sampled_law() -> None:
    rng = np.random.default_rng(3)
    n = 7
    edges: list[list[int | str]] = [["target", 1], ["target", 4]]
    edges += [[i, i % n + 1] for i in range(1, n + 1)] + [[2, 6], [5, 3]]
    g = Graph.from_edges(n, edges)
    ops = LawOperators(g, rng.uniform(0.5, 2.0, n))
    rhat, r_vobj, v_vobj, r_dot, u_prev = (rng.normal(size=(1, n, 2)) for _ in range(5))
    stacked = sampled_input(ops, enclosing_rhs(ops, rhat, r_vobj, v_vobj, r_dot), u_prev)
    a = g.vehicle_adjacency.toarray()
    for i in range(n):
        nb = np.flatnonzero(a[i])
        row = vehicle_sampled_input(
            float(ops.gains[i]),
            float(ops.leader[i]),
            rhat[0, i],
            r_vobj[0, i],
            v_vobj[0, i],
            rhat[0, nb],
            u_prev[0, nb],
            r_dot[0, i],
            r_dot[0, nb],
        )
        np.testing.assert_allclose(row, stacked[0, i], rtol=0, atol=1e-12)


def test_leader_filter_row_stacks_to_the_matrix_filter() -> None:
    rng = np.random.default_rng(4)
    edges: list[list[int | str]] = [["target", i] for i in range(1, 6)] + [[1, 2], [2, 3], [4, 5]]
    g = Graph.from_edges(6, [*edges, [5, 6]], undirected=True)
    ops = FilterOperators(g, 3.0)
    m = ops.index.size
    xc, meas = rng.normal(size=(1, m, 2)), rng.normal(size=(1, m, 2))
    stacked = filter_rhs(ops, xc, meas)
    adj = sp.csr_array(ops.adjacency).toarray()
    for p in range(m):
        nb = np.flatnonzero(adj[p])
        row = leader_filter_rhs(3.0, xc[0, p], meas[0, p], xc[0, nb], meas[0, nb])
        np.testing.assert_allclose(row, stacked[0, p], rtol=0, atol=1e-12)


def test_vehicle_law_without_any_neighbour_stops() -> None:
    u = vehicle_sampled_input(
        1.0, 0.0, np.ones(2), np.zeros(2), np.zeros(2), *[np.zeros((0, 2))] * 2
    )
    np.testing.assert_array_equal(u, np.zeros(2))


# ------------------------------------------------------------------- messages
def _msg(kind: str = "state", src: int = 1, seq: int = 1, boot: int = 5, **body: Any) -> Message:
    base = {"r_vv": [0.0, 1.0], "R": [1.0, 0.0], "u": [0.0, 0.0]} if kind == "state" else {}
    return Message(kind, "blue", src, boot, seq, 1.0, 3, 0.6, {**base, **body})


def test_message_round_trip() -> None:
    m = _msg(xc=[1.0, 2.0], meas=[3.0, 4.0])
    got = decode(encode(m), key("blue", "state", 1), "blue")
    assert got == m


@pytest.mark.parametrize(
    ("payload", "key_expr", "reason"),
    [
        (b"{not json", "encircle/blue/state/1", "malformed"),
        (b"[1, 2]", "encircle/blue/state/1", "malformed"),
        (encode(_msg()).replace(b'"schema":1', b'"schema":2'), "encircle/blue/state/1", "version"),
        (encode(_msg(r_vv=[0.0, 1.0, 2.0])), "encircle/blue/state/1", "size"),
        (encode(_msg(u=[math.nan, 0.0])), "encircle/blue/state/1", "nonfinite"),
        (encode(_msg(R=[math.inf, 0.0])), "encircle/blue/state/1", "nonfinite"),
        (encode(_msg()), "encircle/red/state/1", "team"),
        (
            encode(_msg()).replace(b'"team":"blue"', b'"team":"red"'),
            "encircle/blue/state/1",
            "team",
        ),
        (encode(_msg(src=2)), "encircle/blue/state/1", "sender"),
        (
            encode(_msg()).replace(b'"u":[0.0,0.0]', b'"u":"fast"'),
            "encircle/blue/state/1",
            "malformed",
        ),
    ],
)
def test_bad_messages_are_rejected_with_a_reason(
    payload: bytes, key_expr: str, reason: str
) -> None:
    with pytest.raises(Rejected) as info:
        decode(payload, key_expr, "blue")
    assert info.value.reason == reason


# -------------------------------------------------------------- in-process runs
class LocalRun:
    """A world and N agents on a LocalBus (virtual clock), each with its keys when
    ``keys`` is given."""

    def __init__(
        self,
        sc: Scenario,
        cfg: RuntimeConfig,
        fault_seed: int = 1,
        keys: Path | None = None,
        agent_sc: Scenario | None = None,
    ) -> None:
        self.sc, self.cfg, self.keys, self.bus = sc, cfg, keys, LocalBus()
        #: What the agents are given (the world's scenario unless told otherwise).
        self.agent_sc = sc if agent_sc is None else agent_sc
        self.fault_seed = fault_seed
        self.lines: list[str] = []
        io = NodeIO(self.net(0), boot=1, log=self.lines.append, keyring=self.ring(0))
        self.world = World(sc, cfg, io, settle=0.0)
        self.bus.attach(self.world)
        self.agents = {i: self.new_agent(i, boot=1) for i in range(1, sc.vehicles.count + 1)}

    def ring(self, src: int) -> Keyring | None:
        return None if self.keys is None else Keyring(self.keys, identity(src))

    def net(self, src: int) -> Any:
        t = self.bus.transport()
        if self.cfg.faults.active:
            rng = fault_rng(self.fault_seed, src)
            return FaultyTransport(t, self.cfg.faults, rng, lambda: self.bus.now)
        return t

    def new_agent(self, i: int, boot: int) -> Agent:
        io = NodeIO(self.net(i), boot=boot, log=self.lines.append, keyring=self.ring(i))
        a = Agent(self.agent_sc, i, self.cfg, io)
        self.bus.attach(a)
        return a

    def run(self, **kw: Any) -> None:
        self.bus.run(lambda: self.world.done, **kw)

    def restart(
        self,
        vehicle: int,
        at: int,
        down: int,
        state: dict[str, Any],
        before: Callable[[], None] | None = None,
    ) -> Callable[[float], None]:
        """A hook that stops agent ``vehicle`` at tick ``at`` and starts it again (boot 2)
        ``down`` ticks later, after calling ``before``.

        ``state`` receives the ticks ``killed`` and ``back`` and, in ``tap``, the
        number of messages on the bus at the restart.
        """

        def hook(now: float) -> None:
            w = self.world
            if "killed" not in state and w.tick >= at:
                self.bus.detach(self.agents[vehicle])
                state["killed"] = w.tick
            elif "killed" in state and "back" not in state and w.tick >= state["killed"] + down:
                if before is not None:
                    before()
                self.agents[vehicle] = self.new_agent(vehicle, boot=2)
                state["back"] = w.tick
                state["tap"] = len(self.bus.tap)

        return hook


@pytest.mark.parametrize(
    "sc",
    [EXPERIMENT, FIVE, EXPERIMENT_EST, FIVE_EST, SAFE_FIVE],
    ids=["experiment", "five", "experiment-estimated", "five-estimated", "safe"],
)
def test_local_lockstep_equals_simulate(sc: Scenario) -> None:
    run = LocalRun(sc, RuntimeConfig())
    run.run()
    assert run.world.done
    assert_same_run(run.world.result(), simulate(sc), atol=1e-12)
    assert sum(run.world.missed) == 0
    assert not any(a.rejected["implausible"] for a in run.agents.values())  # no false positive


@pytest.mark.parametrize(
    "sc", [CHANGING, JOIN, SAFE_JOIN], ids=["schedule-loss-lost", "join-respace", "safe"]
)
def test_local_lockstep_of_a_changing_team_equals_simulate_to_the_bit(sc: Scenario) -> None:
    ref = simulate(sc)
    run = LocalRun(sc, RuntimeConfig())
    run.run()
    assert run.world.done and sum(run.world.missed) == 0
    assert not any(a.rejected["implausible"] for a in run.agents.values())  # no false positive
    got = run.world.result()
    np.testing.assert_array_equal(got.time, ref.time)
    for name in (*STATE_VARS, "R_x", "R_y"):
        np.testing.assert_array_equal(got.data[name], ref.data[name], err_msg=name)
    # The failures really happened, and the absent vehicles held still.
    assert sum(a.view.links_down for a in run.agents.values() if a.view) > 100
    present = got.present[0]
    assert not present.all()
    assert np.all(got.data["v"][0][~present] == 0.0)
    if sc.safety.enabled:
        assert sum(a.summary()["safety_constrained"] for a in run.agents.values()) > 100


def test_agents_learn_the_membership_from_the_world_not_from_their_scenario() -> None:
    """The agents are told the join at 5 s and the loss at 9 s; the world (the plant and
    the camera) has them at 3 s and 7 s. The run is the world's scenario's, to the bit:
    the agents' epochs and re-spaced angles come from what the camera reports."""
    told = JOIN.replace(
        events=[{**JOIN.events[0].model_dump(), "time": 5.0}, {**JOIN.events[1].model_dump(),
                "time": 9.0}]
    )  # fmt: skip
    run = LocalRun(JOIN, RuntimeConfig(), agent_sc=told)
    seen: dict[int, list[tuple[int, ...]]] = {i: [] for i in run.agents}

    def watch(now: float) -> None:
        for i, a in run.agents.items():
            if a.view is not None and a.view.epochs and a.tick >= 0:
                here = tuple(int(v) + 1 for v in np.flatnonzero(a.view.present(a.tick * a.sub)))
                if not seen[i] or seen[i][-1] != here:
                    seen[i].append(here)

    run.run(hook=watch)
    assert run.world.done
    for i in run.agents:
        assert seen[i] == [(1, 2, 3, 4, 5), (1, 2, 3, 4, 5, 6), (1, 2, 4, 5, 6)], (i, seen[i])
        membership = [e for e in run.agents[i].events if e["event"] == "membership"]
        assert [e["tick"] for e in membership] == [0, 30, 70]
    got, ref = run.world.result(), simulate(JOIN)
    for name in (*STATE_VARS, "R_x", "R_y"):
        np.testing.assert_array_equal(got.data[name], ref.data[name], err_msg=name)
    # What the agents were told would give another run.
    assert not np.array_equal(simulate(told).data["R_x"], ref.data["R_x"])


def test_an_agent_that_starts_late_learns_the_past_membership() -> None:
    """A report lists every change so far: an agent started after the join (a restart)
    rebuilds the same epochs as one that saw it happen."""
    run = LocalRun(JOIN, RuntimeConfig())
    state: dict[str, Any] = {}
    run.run(hook=run.restart(2, at=40, down=3, state=state))
    back = run.agents[2]
    other = run.agents[1]
    assert back.view is not None and other.view is not None
    assert len(back.view.epochs) == len(other.view.epochs) == 3
    for a, b in zip(back.view.epochs, other.view.epochs, strict=True):
        assert a.start == b.start and np.array_equal(a.present, b.present)
        np.testing.assert_array_equal(a.sources, b.sources)
        np.testing.assert_array_equal(a.targets, b.targets)
    assert back.view.table is not None and other.view.table is not None
    np.testing.assert_array_equal(back.view.table, other.view.table)
    ticks = [e["tick"] for e in back.events if e["event"] == "membership"]
    assert len(ticks) == 2 and 30 < state["back"] <= ticks[0] < 70 == ticks[1]


@pytest.mark.parametrize(("change", "field"), UNSUPPORTED, ids=["exact", "estimated"])
def test_what_the_runtime_does_not_run_of_a_changing_team_is_refused_in_one_line(
    change: dict[str, Any], field: str
) -> None:
    with pytest.raises(ScenarioError) as info:
        sc = CHANGING.replace(**change)
        Agent(sc, 1, RuntimeConfig(), NodeIO(LocalBus().transport(), boot=1))
    assert str(info.value).startswith(f"{field}: ") and "\n" not in str(info.value)


def test_the_safety_filter_acts_in_the_runtime_and_agents_see_only_their_neighbourhood() -> None:
    from encircle.vehicles import virtual_point

    run = LocalRun(SAFE_FIVE, RuntimeConfig())
    run.run()
    summaries = [a.summary() for a in run.agents.values()]
    assert sum(x["safety_constrained"] for x in summaries) > 10  # the filter acted
    # The agents' infeasible solves are the kernels' (the start is inside the tightened
    # sampled distances, so there are some).
    ref = simulate(SAFE_FIVE, record="metrics").metrics["safety_infeasible"]
    assert sum(x["safety_infeasible"] for x in summaries) == ref
    assert run.world.result().metrics["collisions"] == 0
    # Each proximity report lists, by number, exactly the vehicles within the sensing radius.
    radius = SAFE_FIVE.safety_limits.sensing_radius
    poses: dict[tuple[int, int], np.ndarray] = {}
    reports = []
    for k_obs, payload in run.bus.tap:
        if "/obs/" in k_obs:
            msg = decode(payload, k_obs, run.cfg.team)
            i = int(k_obs.rsplit("/", 1)[1])
            poses[msg.tick, i] = np.asarray(msg.body["pose"])
            reports.append((msg.tick, i, msg.body["proximity"]))
    assert len(reports) > 5 * 20
    offset = SAFE_FIVE.vehicles.offset
    for tick, i, prox in reports:
        listed = [v["vehicle"] for v in prox["vehicles"]]
        assert listed == sorted(listed) and i not in listed
        me = virtual_point(poses[tick, i], *offset)
        for j in range(1, 6):
            if j != i:
                gap = float(np.hypot(*(me - virtual_point(poses[tick, j], *offset))))
                assert (j in listed) == (gap <= radius), (tick, i, j, gap)


def test_the_estimated_mode_with_a_faster_sensor_is_refused() -> None:
    sc = FIVE_EST.replace(**{"sensor.period": 0.02})
    with pytest.raises(ScenarioError, match=r"sensor\.period") as info:
        Agent(sc, 1, RuntimeConfig(), NodeIO(LocalBus().transport(), boot=1))
    assert "\n" not in str(info.value)


def test_local_bad_messages_are_counted_and_never_acted_on() -> None:
    run = LocalRun(EXPERIMENT, RuntimeConfig(team="blue"))
    agent2 = run.agents[2]
    injected: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
    captured: list[bytes] = []

    def inject(now: float) -> None:
        # Once, mid-run: every kind of bad message at agent 2 (which listens to 1 and 3).
        if captured or not run.world.tick == 20:
            return
        real = [p for k, p in run.bus.tap if k == "encircle/blue/state/1"]
        captured.extend(real[-2:])
        old, new = (json.loads(p) for p in captured)
        ke = "encircle/blue/state/1"
        bad = [
            ("malformed", ke, b"\x00\xff garbage"),
            ("malformed", ke, json.dumps({**new, "seq": new["seq"] + 50, "r_vv": "x"}).encode()),
            ("version", ke, json.dumps({**new, "schema": 0, "seq": new["seq"] + 51}).encode()),
            ("size", ke, json.dumps({**new, "seq": new["seq"] + 52, "u": [1.0]}).encode()),
            ("nonfinite", ke, encode(_msg("state", 1, 10**6, new["boot"], u=[math.nan, 0.0]))),
            ("team", ke, json.dumps({**new, "team": "red", "seq": new["seq"] + 53}).encode()),
            ("sender", ke, json.dumps({**new, "src": 3, "seq": new["seq"] + 54}).encode()),
            ("replayed", ke, captured[1]),
            ("replayed", ke, json.dumps({**new, "boot": new["boot"] - 1}).encode()),
            ("out_of_order", ke, captured[0]),
            ("nonfinite", key("blue", "obs", 2), json.dumps({**old, "src": 0, "type": "obs",
             "pose": [math.nan, 0.0, 0.0], "seq": 10**6}).encode()),
        ]  # fmt: skip
        for reason, k, payload in bad:
            injected[reason] += 1
            run.bus.inject(k, payload)
        assert old["seq"] < new["seq"]

    ref = simulate(EXPERIMENT)
    run.run(hook=inject)
    assert captured, "the injection did not happen"
    # Agent 2 has seen none of these before; malformed team keys are refused before parsing.
    got = dict(agent2.rejected)
    assert got == injected
    assert_same_run(run.world.result(), ref, atol=1e-12)


def test_local_message_loss_is_deterministic_and_still_encloses() -> None:
    sc = load_preset("paper-experiment").replace(duration=20.0)
    cfg = RuntimeConfig(deadline=0.1, faults=Faults(loss=0.1))
    runs = [LocalRun(sc, cfg, fault_seed=11) for _ in range(2)]
    for run in runs:
        run.run()
    a, b = (r.world.result() for r in runs)
    np.testing.assert_array_equal(a.data["x"], b.data["x"])
    lost = sum(r.net.counts["lost"] for r in runs[0].agents.values())
    assert lost > 20  # the faults really happened
    err = np.abs(a.errors["err_radius"][0])
    assert err[-err.shape[0] // 4 :].max() < 0.1


def test_local_killed_follower_rejoins() -> None:
    sc = FIVE
    cfg = RuntimeConfig(deadline=0.2, stale_ticks=3)
    run = LocalRun(sc, cfg)
    state: dict[str, Any] = {}
    run.run(hook=run.restart(4, at=30, down=8, state=state))
    w = run.world
    assert w.done and w.filled == w.time.size
    res = w.result()
    assert np.isfinite(res.data["x"]).all()
    events = [(e["event"], e.get("vehicle"), e.get("neighbour")) for e in w.events]
    assert ("vehicle_stopped", 4, None) in events and ("vehicle_resumed", 4, None) in events
    for j in (3, 5):  # vehicle 4's out-neighbours drop it and take it back
        ev = [(e["event"], e.get("neighbour")) for e in run.agents[j].events]
        assert ("neighbour_dropped", 4) in ev and ("neighbour_rejoined", 4) in ev
    assert run.agents[4].ticks_computed > 10


# --------------------------------------------------------------- over Zenoh
needs_zenoh = pytest.mark.skipif(
    importlib.util.find_spec("zenoh") is None, reason="the runtime extra (eclipse-zenoh) is absent"
)


def _case_path(tmp_path: Path, sc: Scenario) -> Path:
    path = tmp_path / f"{sc.name}.json"
    path.write_text(json.dumps(sc.to_dict()), encoding="utf-8")
    return path


@pytest.mark.slow
@needs_zenoh
@pytest.mark.parametrize(
    "sc",
    [EXPERIMENT, FIVE, FIVE_EST, SAFE_FIVE],
    ids=["experiment", "five", "five-estimated", "safe"],
)
def test_launched_lockstep_equals_simulate(tmp_path: Path, sc: Scenario) -> None:
    # Agents with the safety filter load its compiled QP before they report ready: give a
    # loaded machine time to start them.
    cfg = RuntimeConfig(team="t1", startup_timeout=120.0)
    report = launch(_case_path(tmp_path, sc), tmp_path / "out", cfg)
    assert all(code == 0 for code in report.returncodes.values()), report.returncodes
    assert report.world["complete"]
    assert_same_run(report.result, simulate(sc), atol=1e-9)
    assert (tmp_path / "out" / "metrics.json").exists()
    assert sum(sum(a[0]["rejected"].values()) for a in report.agents.values()) == 0


@pytest.mark.slow
@needs_zenoh
@pytest.mark.parametrize("sc", [CHANGING, JOIN], ids=["schedule-loss-lost", "join-respace"])
def test_launched_changing_team_equals_simulate(tmp_path: Path, sc: Scenario) -> None:
    cfg = RuntimeConfig(team="t6", startup_timeout=120.0)
    report = launch(_case_path(tmp_path, sc), tmp_path / "out", cfg)
    assert all(code == 0 for code in report.returncodes.values()), report.returncodes
    assert report.world["complete"] and report.health.ok, report.health.problems
    ref = simulate(sc)
    assert_same_run(report.result, ref, atol=1e-9)
    np.testing.assert_allclose(report.result.data["R_x"], ref.data["R_x"], rtol=0, atol=1e-9)
    assert sum(a[0]["links_down"] for a in report.agents.values()) > 100
    ticks = [e["tick"] for e in report.world["events"] if e["event"] == "membership"]
    assert ticks[0] == 0 and len(ticks) == 1 + len(sc.events)


@pytest.mark.slow
@needs_zenoh
def test_launched_with_loss_encloses(tmp_path: Path) -> None:
    sc = load_preset("paper-experiment").replace(duration=20.0)
    cfg = RuntimeConfig(team="t2", deadline=0.1, faults=Faults(loss=0.1, seed=3))
    report = launch(_case_path(tmp_path, sc), tmp_path / "out", cfg)
    assert report.world["complete"]
    lost = sum(a[0]["faults"]["lost"] for a in report.agents.values())
    assert lost > 10
    err = np.abs(report.result.errors["err_radius"][0])
    assert err[-err.shape[0] // 4 :].max() < 0.1


@pytest.mark.slow
@needs_zenoh
def test_launched_kill_and_restart_follower(tmp_path: Path) -> None:
    # Real time, 16 s: a lock-step run no longer waits for a killed agent (below), so it
    # would end before the restarted process is up (which takes seconds on a loaded machine).
    cfg = RuntimeConfig(team="t3", clock="realtime", stale_ticks=3)
    sc = FIVE.replace(duration=16.0)
    report = launch(_case_path(tmp_path, sc), tmp_path / "out", cfg, kills=[Kill(4, 3.0, 3.3)])
    w = report.world
    assert w["complete"], w
    res = report.result
    assert res.complete and np.isfinite(res.data["x"]).all()
    # The others keep their deadlines: within the health's 5 %, plus the world's own
    # overruns (steps it ran a dt late: what a loaded machine costs in real time).
    for i in (1, 2, 3, 5):
        allowed = 0.05 * w["ticks"] + w["overruns"]
        assert w["missed_deadlines"][str(i)] <= allowed, (w["missed_deadlines"], w["overruns"])
    assert w["missed_deadlines"]["4"] > 0
    names = [(e["event"], e.get("vehicle")) for e in w["events"]]
    assert ("vehicle_stopped", 4) in names and ("vehicle_resumed", 4) in names
    assert ("agent_gone", 4) in names
    second = report.agents[4][1]
    assert second["ticks_computed"] > 5
    for j in (3, 5):
        ev = [(e["event"], e.get("neighbour")) for e in report.agents[j][0]["events"]]
        assert ("neighbour_dropped", 4) in ev and ("neighbour_rejoined", 4) in ev
        assert ("neighbour_gone", 4) in ev


@pytest.mark.slow
@needs_zenoh
def test_a_killed_lockstep_agent_is_noticed_at_once(tmp_path: Path) -> None:
    """Lock-step with a 5 s deadline: agent 3 killed at 2 s (of 10). The world and agent
    2 notice when its session goes (its liveliness token), so no later tick waits for its
    command or its state (before, each of the 40 ticks would have waited the deadline)."""
    cfg = RuntimeConfig(team="t7", deadline=5.0)
    report = launch(_case_path(tmp_path, EXPERIMENT), tmp_path / "out", cfg, kills=[Kill(3, 2.0)])
    w = report.world
    assert w["complete"] and w["deadline_waits"] <= 1, w["deadline_waits"]
    names = [(e["event"], e.get("vehicle")) for e in w["events"]]
    assert names.index(("agent_gone", 3)) < names.index(("vehicle_stopped", 3))
    ev = report.agents[2][0]
    assert ("neighbour_gone", 3) in [(e["event"], e.get("neighbour")) for e in ev["events"]]
    assert ev["waits_expired"] <= 1
    assert report.health.ok, report.health.problems  # a vehicle killed on purpose


@pytest.mark.slow
@needs_zenoh
def test_launched_realtime_rejects_bad_messages(tmp_path: Path) -> None:
    import zenoh

    from encircle.runtime.launch import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = load_preset("paper-experiment").replace(duration=4.0)
    cfg = RuntimeConfig(team="t4", clock="realtime", listen=(ep,), connect=(ep,))
    box: dict[str, Any] = {}
    worker = threading.Thread(
        target=lambda: box.update(report=launch(_case_path(tmp_path, sc), tmp_path / "out", cfg))
    )
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    seen: list[bytes] = []
    ticks: list[int] = []
    worker.start()
    session = zenoh.open(conf)
    try:
        sub = session.declare_subscriber(
            "encircle/t4/state/1", lambda s: seen.append(bytes(s.payload.to_bytes()))
        )
        clk = session.declare_subscriber(
            "encircle/t4/clock/0", lambda s: ticks.append(json.loads(s.payload.to_bytes())["tick"])
        )
        end = time.monotonic() + 60
        while (not ticks or ticks[-1] < 5 or len(seen) < 2) and time.monotonic() < end:
            time.sleep(0.01)
        old, new = (json.loads(p) for p in seen[-2:])
        ke = "encircle/t4/state/1"
        bad = [
            ("malformed", b"{{{"),
            ("version", json.dumps({**new, "schema": 7, "seq": new["seq"] + 100}).encode()),
            ("size", json.dumps({**new, "r_vv": [1.0, 2.0, 3.0], "seq": new["seq"] + 101})),
            ("nonfinite", json.dumps({**new, "R": [math.nan, 1.0], "seq": new["seq"] + 102})),
            ("team", json.dumps({**new, "team": "t5", "seq": new["seq"] + 103}).encode()),
            ("sender", json.dumps({**new, "src": 2, "seq": new["seq"] + 104}).encode()),
            ("replayed", json.dumps({**new, "boot": new["boot"] - 1}).encode()),
            ("out_of_order", json.dumps(old).encode()),
        ]
        for _, payload in bad:
            session.put(ke, payload if isinstance(payload, bytes) else payload.encode())
        worker.join(timeout=90)
        sub.undeclare()
        clk.undeclare()
    finally:
        session.close()
        worker.join(timeout=30)
    report = box["report"]
    assert all(code == 0 for code in report.returncodes.values()), report.returncodes
    assert report.world["complete"]
    rejected = report.agents[2][0]["rejected"]
    for reason, _ in bad:
        assert rejected[reason] >= 1, (reason, rejected)
    assert sum(rejected.values()) == len(bad)
    assert report.world["latency_count"] > 0
    err = np.abs(report.result.errors["err_radius"][0])
    assert np.isfinite(err).all() and err[-1].max() < err[0].max()


@pytest.mark.parametrize("text", ["2@nan", "2@5:3", "2@-1", "0@1", "2@inf", "2@1:1", "x@1", "2"])
def test_kill_refuses_impossible_times(text: str) -> None:
    with pytest.raises(ScenarioError, match=r"^--kill: got .*expected VEHICLE@TIME"):
        Kill.parse(text)


def test_kill_parses_a_kill_and_a_restart() -> None:
    assert Kill.parse("2@1.5:3") == Kill(2, 1.5, 3.0)
    assert Kill.parse("3@0") == Kill(3, 0.0, None)
