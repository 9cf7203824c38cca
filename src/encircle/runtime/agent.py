r"""One vehicle's digital controller and, on a leader, its consensus filter.

At tick k, on its observation from the world (own pose, and on a leader the
held measurement :math:`\tilde r_i^k` and the target's measured velocity and
heading), agent i

1. advances its filter by one Euler step of the previous tick's derivative,
   :math:`x_i^{c,k} = x_i^{c,k-1} + T_s \dot x_i^{c,k-1}` (the first
   observation initialises :math:`x_i^c = \tilde r_i`), the update that
   :func:`encircle.simulate` makes in sampled mode in its compiled kernels
   (the agent computes it with its own NumPy arithmetic, one row at a time);
2. publishes its state :math:`(r_{vv,i}^k, R_i, u_i^{k-1}, x_i^{c,k}, \tilde r_i^k)`
   to its out-neighbours;
3. waits for the states of tick k of its in-neighbours (at most
   ``RuntimeConfig.neighbour_wait`` s), then evaluates its own row of the
   sampled law, :func:`encircle.control.vehicle_sampled_input`,
   :math:`u_i^k = (q_i^k + \sum_j a_{ij} u_j^{k-1})/\deg_i`, and of the filter,
   :func:`encircle.filters.leader_filter_rhs` over :math:`\mathcal J_i = \mathcal N_i\cup\{i\}`;
4. with the safety filter on, filters :math:`u_i^k` from the world's proximity
   report (the true target and the vehicles within the sensing radius), the
   sampled filter of :func:`encircle.simulate` (``Agent._safe_input``): the
   published :math:`u_i^{k}` is then the filtered one, as the kernels feed back;
5. sends :math:`[v, \omega] = \operatorname{sat}(B^{-1}u_i^k)` to the world.

A neighbour whose newest state is older than ``stale_ticks`` ticks is dropped
from the sums (:math:`\deg_i` renormalised) and logged; it is taken back, and
logged, as soon as a fresh state arrives. The agent knows only its own row of
the graph: its in-neighbours, whether it and they see the target, its gain
and its enclosing position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..control import vehicle_sampled_input
from ..errors import ScenarioError
from ..filters import leader_filter_rhs
from ..graph import ROBUSTNESS_LIMIT
from ..kernels.build import safety as safety_group
from ..plan import Plan, make_plan, time_grid
from ..safety import INFEASIBLE, UNCHANGED, escape_update, filter_inputs
from ..scenario import Scenario, is_multiple
from ..tracking import kinematics, nca_model, track_update, tracking_gains
from ..vehicles import inverse_input, saturate, virtual_point
from .clock import NodeBase, NodeIO
from .config import RuntimeConfig
from .messages import AHEAD_TICKS, Message, key
from .plausible import ISOLATE_AFTER, Bounds, Plausibility
from .team import TeamView
from .transport import GONE

if TYPE_CHECKING:
    pass

__all__ = ["Agent", "AgentRow", "check_supported"]

HELLO_PERIOD = 0.1


def check_supported(sc: Scenario) -> None:
    """Refuse scenario features the runtime does not implement, naming the key."""
    if sc.mode != "sampled":
        raise ScenarioError(
            "mode",
            f"got {sc.mode!r}, expected 'sampled': the runtime is the digital controller "
            "(set mode = 'sampled' and sample_period)",
        )
    if sc.filter.target_velocity == "estimated" and not is_multiple(
        sc.sensor.period, sc.sample_period
    ):
        raise ScenarioError(
            "sensor.period",
            f"got {sc.sensor.period} s with filter.target_velocity = 'estimated', expected a "
            f"whole multiple of sample_period = {sc.sample_period} s: an agent sees the "
            "measurement only at its ticks",
        )
    if sc.formation.kind != "circle":
        raise ScenarioError(
            "formation.kind",
            f"got {sc.formation.kind!r}, expected 'circle': the runtime implements the fixed "
            "enclosing positions (16) only",
        )


def check_resilient(sc: Scenario, f: int) -> None:
    """Refuse the resilient law (W-MSR, ``f`` > 0) on a graph that is not (2f + 1)-robust,
    or on a changing team, naming the option."""
    if f <= 0:
        return
    if sc.changing:
        raise ScenarioError("--resilient", f"got {f}, expected 0 on a changing team")
    g = sc.network
    if g.n > ROBUSTNESS_LIMIT:
        raise ScenarioError(
            "--resilient", f"got {f} on {g.n} vehicles: robustness is checked up to "
            f"{ROBUSTNESS_LIMIT}",
        )  # fmt: skip
    r = g.robustness()
    if r < 2 * f + 1:
        raise ScenarioError(
            "--resilient",
            f"got F = {f}, expected a vehicle graph that is {2 * f + 1}-robust; this one is "
            f"{r}-robust (see `encircle check`)",
        )


def msr_keep(values: np.ndarray, own: float, f: int) -> np.ndarray:
    """W-MSR's selection (LeBlanc et al. 2013): which of ``values`` (shape (d,)) are kept
    when the ``f`` largest above ``own`` and the ``f`` smallest below it are dropped
    (all of those above, or below, when there are fewer than ``f``)."""
    keep = np.ones(values.size, dtype=bool)
    order = np.argsort(values, kind="stable")
    above = [int(x) for x in order[::-1] if values[x] > own][:f]
    below = [int(x) for x in order if values[x] < own][:f]
    keep[above + below] = False
    return keep


@dataclass(frozen=True)
class AgentRow:
    """What vehicle i knows: its row of the graph and its own parameters.

    Attributes
    ----------
    vehicle : int
        1-based number.
    in_neighbours : tuple of int
        1-based numbers j with :math:`a_{ij} = 1` (vehicles only).
    leader_neighbours : tuple of int
        Those of them that are leaders (the filter's :math:`\\mathcal N_i`).
    leader : bool
        :math:`b_i`.
    gain : float
        :math:`k_i`, 1/s.
    position : numpy.ndarray, shape (2,)
        :math:`R_i` of (16), m.
    """

    vehicle: int
    in_neighbours: tuple[int, ...]
    leader_neighbours: tuple[int, ...]
    leader: bool
    gain: float
    position: np.ndarray

    @classmethod
    def from_scenario(cls, sc: Scenario, vehicle: int) -> AgentRow:
        """Vehicle ``vehicle``'s row of the scenario's run setup."""
        return cls.from_plan(make_plan(sc), vehicle)

    @classmethod
    def from_plan(cls, plan: Plan, vehicle: int) -> AgentRow:
        """Vehicle ``vehicle``'s row of a run setup (:func:`encircle.plan.make_plan`)."""
        n = plan.n
        if not 1 <= vehicle <= n:
            raise ScenarioError("vehicle", f"got {vehicle}, expected a vehicle number 1..{n}")
        law = plan.law
        i = vehicle - 1
        row = law.adjacency[[i], :].toarray().ravel()
        nbrs = tuple(int(j) + 1 for j in np.flatnonzero(row))
        mask = law.graph.leader_mask
        lead_nbrs = tuple(j for j in nbrs if mask[j - 1])
        return cls(vehicle, nbrs, lead_nbrs, bool(mask[i]), float(law.gains[i]), plan.r_fixed[i])


@dataclass
class _Neighbour:
    tick: int
    r_vv: np.ndarray
    r: np.ndarray
    u: np.ndarray
    xc: np.ndarray | None
    meas: np.ndarray | None


class Agent(NodeBase):
    """The state machine of one vehicle (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    vehicle : int
        1-based vehicle number.
    config : RuntimeConfig
    io : NodeIO
        Its transport, incarnation (e.g. ``time.time_ns()`` at start), log and keys.
    """

    def __init__(self, scenario: Scenario, vehicle: int, config: RuntimeConfig, io: NodeIO) -> None:
        check_supported(scenario)
        check_resilient(scenario, config.resilient)
        super().__init__(config.team, vehicle, io)
        plan = make_plan(scenario)
        self.row = AgentRow.from_plan(plan, vehicle)
        p = plan.vehicle
        self.alpha, self.beta = p.alpha, p.beta
        self.v_max, self.omega_max = p.v_max, p.omega_max
        self.period = scenario.sample_period
        self.filter_on = plan.filter_on
        self.filter_gain = plan.filt.gain
        self.filter_velocity = scenario.filter.target_velocity == "filter"
        self.noisy = plan.noisy
        self.estimated = scenario.filter.target_velocity == "estimated"
        grid = time_grid(scenario)
        if self.estimated:
            # The leader's own Kalman filter of the target (encircle.tracking), updated at
            # each new sensor sample it observes.
            jerk = scenario.filter.jerk_density
            self.sensor_period = grid.sensor_period
            self.tracking = tracking_gains(
                grid.sensor_period, jerk, scenario.covariance, grid.n_samples
            )
            self.phi = nca_model(grid.sensor_period, jerk)[0]
        self.track: np.ndarray | None = None
        self.track_sample = -1
        self.tracked = 0
        self.config = config
        self._safety_setup(plan)
        self.wait = config.neighbour_wait(scenario.sample_period)
        self.stale = config.stale(scenario)
        self.sub = grid.sub
        self.sample_index = grid.sample_index
        #: A changing team: links, their draws and the observed membership (else None).
        self.view: TeamView | None = None
        if scenario.changing:
            seed = scenario.seed if config.seed is None else int(config.seed)
            self.view = TeamView(plan, grid, vehicle, seed, self.stale)
        self.here = True
        self.on_links = np.ones(len(self.row.in_neighbours), dtype=bool)
        self.target_now = True
        self.held: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.est_held = (np.zeros(2), np.zeros(2))
        self.meas_held: np.ndarray | None = None
        self.meas_now: np.ndarray | None = None
        self.r_now = self.row.position

        self.tick = -1
        self.waiting = False
        self.deadline = math.inf
        self.obs: Message | None = None
        self.xc: np.ndarray | None = None
        self.d_filter: np.ndarray | None = None
        self.u_last = np.zeros(2)
        self.neighbours: dict[int, _Neighbour] = {}
        self.active: set[int] = set(self.row.in_neighbours)
        self.heard_hello: set[int] = set()
        self.started = False
        self.next_hello = 0.0
        self.last_world = 0.0
        self.ticks_computed = 0
        self.waits_expired = 0
        #: In-neighbours ignored for the rest of the run, and why.
        self.isolated: dict[int, str] = {}
        #: In-neighbours whose session is gone (killed): not waited for.
        self.gone: set[int] = set()
        #: The plausibility checks of what the agent is told, and each sender's failures.
        self.plausible = Plausibility(
            Bounds.from_plan(plan, config.max_speed, config.max_turn_rate)
        )
        self.implausible: dict[int, int] = {}
        self.last_tick = grid.n_steps // grid.sub

    # -------------------------------------------------------------- node API
    def start(self, now: float) -> None:
        self._now = now
        t = self.team
        i = self.row.vehicle
        self.net.subscribe(key(t, "obs", i))
        self.net.subscribe(key(t, "clock", 0))
        for j in self.row.in_neighbours:
            # Declared before the hello subscription, so hearing j's hello implies
            # j's states reach us too.
            self.net.subscribe(key(t, "state", j))
        for j in self.row.in_neighbours:
            self.net.subscribe(key(t, "hello", j))
        self.net.watch(key(t, "alive", 0))
        self._watch_neighbours()
        self.last_world = now
        self.event("started", in_neighbours=list(self.row.in_neighbours), leader=self.row.leader)

    def poll(self, now: float) -> float:
        self._now = now
        wake = self.net.flush(now)
        if self.waiting and now >= self.deadline:
            self.waits_expired += 1
            self._compute(now)
        if self.waiting:
            wake = min(wake, self.deadline)
        if not self.started:
            if now >= self.next_hello:
                ready = self.heard_hello >= set(self.row.in_neighbours)
                self.send("hello", self.row.vehicle, -1, 0.0, {"ready": ready})
                self.next_hello = now + HELLO_PERIOD
            wake = min(wake, self.next_hello)
            limit = self.config.startup_timeout
        else:
            limit = self.config.idle_timeout
        if now - self.last_world > limit:
            self.event("world_silent", seconds=round(now - self.last_world, 3))
            self.done = True
        return min(wake, self.last_world + limit)

    def handle(self, key_expr: str, payload: bytes, now: float) -> None:
        self._now = now
        if key_expr.startswith(GONE):
            self._on_gone(key_expr[len(GONE) :])
            return
        msg = self.accept(key_expr, payload)
        if msg is None:
            return
        if msg.type == "obs":
            self.last_world = now
            self._on_obs(msg, now)
        elif msg.type == "state":
            self._on_state(msg, now)
        elif msg.type == "hello":
            self.heard_hello.add(msg.src)
        elif msg.type == "clock":
            self.last_world = now
            if msg.body["done"]:
                self.event("stop", tick=msg.tick)
                self.done = True

    def observe(self, msg: Message, now: float) -> None:
        """Start tick ``msg.tick`` from an observation checked by its source (not the
        Zenoh world's: a ROS 2 robot's, :mod:`encircle.runtime.ros2.agent`)."""
        self._now = now
        self.last_world = now
        self._on_obs(msg, now)

    def ahead(self, msg: Message) -> bool:
        # Before its first tick an agent (e.g. a restarted one) takes the world's tick as it
        # is (bounded by the run's last tick).
        return (
            self.started
            and msg.type in ("obs", "state", "clock")
            and msg.tick > self.tick + AHEAD_TICKS
        )

    def on_conflict(self, src: int) -> None:
        """Two sources speak for ``src``: a neighbour is isolated (its link treated as
        lost for the rest of the run); a second world is refused, the first one kept."""
        super().on_conflict(src)
        self.isolate(src, "conflict")

    def _watch_neighbours(self) -> None:
        """Announce this agent's liveliness token and watch its in-neighbours': a killed
        neighbour is noticed when its session goes, not after a wait for its state."""
        t = self.team
        self.net.announce(key(t, "alive", self.row.vehicle))
        for j in self.row.in_neighbours:
            self.net.watch(key(t, "alive", j))

    def _on_gone(self, token: str) -> None:
        """A watched liveliness token vanished: the world's (nobody will end the run) or a
        neighbour's (not waited for until it speaks again)."""
        who = int(token.rsplit("/", 1)[1])
        if who == 0:
            self.event("world_gone", tick=self.tick)
            self.done = True
            return
        if who in self.row.in_neighbours and who not in self.gone:
            self.gone.add(who)
            self.event("neighbour_gone", neighbour=who, tick=self.tick)
            if self.waiting:
                self._maybe_compute(self._now)

    def ignores(self, src: int) -> bool:
        # An isolated neighbour's messages are not read (nor their signatures checked).
        return src in self.isolated

    def _plausible_state(self, msg: Message) -> bool:
        """Whether neighbour ``msg.src``'s state passes the plausibility checks
        (:mod:`~encircle.runtime.plausible`); a neighbour that fails
        :data:`~encircle.runtime.plausible.ISOLATE_AFTER` times is isolated."""
        j = msg.src
        why = self.plausible.state(j, msg.tick, msg.body)
        if why is None:
            return True
        self.refuse("implausible", key(self.team, "state", j), why, j)
        self.implausible[j] = self.implausible.get(j, 0) + 1
        if self.implausible[j] >= ISOLATE_AFTER:
            self.isolate(j, "implausible")
        return False

    def isolate(self, j: int, why: str) -> None:
        """Ignore in-neighbour ``j`` for the rest of the run, as a lost link: it leaves
        the sums at once (deg_i renormalised), and is named in the summary."""
        if j == 0 or j in self.isolated or j not in self.row.in_neighbours:
            return
        self.isolated[j] = why
        self.neighbours.pop(j, None)
        self.active.discard(j)
        self.event("neighbour_isolated", neighbour=j, tick=self.tick, reason=why)
        if self.waiting:
            self._maybe_compute(self._now)

    # ------------------------------------------------------------ the tick
    def _on_obs(self, msg: Message, now: float) -> None:
        if msg.tick <= self.tick:
            return
        why = self.plausible.obs(msg.tick, msg.body)
        if why is not None:
            # Not acted on: no command this tick (the world's watchdog stops the vehicle
            # if this goes on).
            self.refuse("implausible", "obs", why, 0)
            return
        if self.safety is not None and "proximity" not in msg.body:
            self.refuse("malformed", "obs", "obs without proximity")
            return
        if self.row.leader and ("meas" not in msg.body or "target" not in msg.body):
            self.refuse("malformed", "obs", "leader obs without meas")
            return
        if self.view is not None and "members" not in msg.body:
            self.refuse("malformed", "obs", "obs without members")
            return
        if self.waiting:
            # The next observation came before the neighbours did: finish the old tick.
            self._compute(now)
        if not self.started:
            self.started = True
            self.event("first_tick", tick=msg.tick)
        self.obs = msg
        self.tick = msg.tick
        pose = np.asarray(msg.body["pose"])
        meas = np.asarray(msg.body["meas"]) if self.row.leader else None
        if self.view is not None:
            meas = self._team_obs(msg, meas)
        self.meas_now = meas
        if self.row.leader and self.filter_on:
            assert meas is not None
            if self.xc is None:
                # A restarted leader takes back the filter state of its last command.
                held = msg.vec("xc")
                self.xc = meas.copy() if held is None else np.asarray(held)
            elif self.d_filter is not None:
                self.xc = self.xc + self.period * self.d_filter
            self.d_filter = None
        if self.row.leader and self.estimated:
            assert meas is not None
            self._track(meas, msg.t)
        r_vv = virtual_point(pose, self.alpha, self.beta)
        body: dict[str, Any] = {
            "r_vv": r_vv.tolist(),
            "R": self.r_now.tolist(),
            "u": self.u_last.tolist(),
        }
        if self.row.leader:
            assert meas is not None
            body["meas"] = meas.tolist()
            if self.xc is not None:
                body["xc"] = self.xc.tolist()
        self.send("state", self.row.vehicle, msg.tick, msg.t, body)
        self.waiting = True
        self.deadline = now + self.wait
        self._maybe_compute(now)

    def _team_obs(self, msg: Message, meas: np.ndarray | None) -> np.ndarray | None:
        """A changing team at the start of a tick: the membership the observation reports,
        the epoch in force, the view of the target (link E + i) and the held measurement,
        the circle's R_i. Returns the measurement to use (held while the view is down)."""
        team = self.view
        assert team is not None
        k = msg.tick
        s = k * self.sub
        if team.observe(msg.body["members"]):
            gone = [int(v) + 1 for v in np.flatnonzero(~team.present(s))]
            self.event("membership", tick=k, absent=gone)
        self.on_links, on_target = team.in_graph(s)
        if self.isolated:
            # An isolated neighbour's link is out of the graph, as a lost vehicle's is.
            self.on_links &= ~np.isin(team.senders + 1, list(self.isolated))
        self.here = bool(team.present(s)[team.i])
        d = self.on_links.size
        lane = np.array([d])
        self.target_now = bool(team.deliver(k, lane, np.array([on_target]), np.ones(1, bool))[0])
        if team.respace:
            self.r_now = team.position(s, team.i)[0]
        if meas is None:
            return None
        # The measurement of the first sensor sample is always taken (the filter starts
        # from it); later ones only while the view of the target delivers.
        if self.meas_held is None or self.target_now or self.sample_index[s] == 0:
            self.meas_held = meas
        return self.meas_held

    def _team_inputs(
        self, k: int
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """A changing team's law inputs at tick k: b_i and, over the links in the law,
        the held r_hat_j, u_j^(k-1) and (re-spacing) R_i', R_j'."""
        team = self.view
        assert team is not None
        senders = team.senders
        d = senders.size
        lanes = slice(0, d)
        arrived = np.zeros(d, dtype=bool)
        for lane, j in enumerate(senders):
            nb = self.neighbours.get(int(j) + 1)
            arrived[lane] = nb is not None and nb.tick == k
        now = team.deliver(k, lanes, self.on_links, arrived)
        for x in np.flatnonzero(now).tolist():
            nb = self.neighbours[int(senders[x]) + 1]
            self.held[x] = (nb.r_vv - nb.r, nb.u)
        use = np.flatnonzero(team.weights(lanes))
        rhat_n = np.array([self.held[int(x)][0] for x in use]).reshape(-1, 2)
        u_n = np.array([self.held[int(x)][1] for x in use]).reshape(-1, 2)
        b = 1.0 if team.weights(np.array([d]))[0] else 0.0
        if not team.respace:
            return b, rhat_n, u_n, None, None
        s = k * self.sub
        r_dot = team.position(s, team.i)[1]
        r_dot_n = np.array([team.position(s, int(senders[x]))[1] for x in use]).reshape(-1, 2)
        return b, rhat_n, u_n, r_dot, r_dot_n

    def _track(self, meas: np.ndarray, t: float) -> None:
        """The Kalman update of a new sensor sample (the sample held at time t)."""
        sample = math.floor(t / self.sensor_period + 1e-9)
        if sample <= self.track_sample:
            return
        count = min(self.tracked, self.tracking.gain.shape[0] - 1)
        phi = None if self.track is None else self.phi
        prev = np.zeros(6) if self.track is None else self.track
        self.track = track_update(prev, meas, self.tracking.gain[count], phi)
        self.track_sample = sample
        self.tracked += 1

    def _on_state(self, msg: Message, now: float) -> None:
        j = msg.src
        if j not in self.row.in_neighbours or j in self.isolated:
            return
        if not self._plausible_state(msg):
            return
        self.gone.discard(j)  # a restarted neighbour speaks again
        xc = msg.vec("xc")
        meas = msg.vec("meas")
        self.neighbours[j] = _Neighbour(
            msg.tick,
            np.asarray(msg.body["r_vv"]),
            np.asarray(msg.body["R"]),
            np.asarray(msg.body["u"]),
            None if xc is None else np.asarray(xc),
            None if meas is None else np.asarray(meas),
        )
        if self.waiting:
            self._maybe_compute(now)

    def _fresh(self, j: int) -> bool:
        nb = self.neighbours.get(j)
        return nb is not None and self.tick - nb.tick <= self.stale

    def _maybe_compute(self, now: float) -> None:
        # Wait for every in-neighbour not yet dropped; a dropped one is not waited for.
        for j in self.row.in_neighbours:
            if j not in self.active or j in self.gone:
                continue
            nb = self.neighbours.get(j)
            if nb is None or nb.tick < self.tick:
                return
        self._compute(now)

    def _compute(self, now: float) -> None:
        assert self.obs is not None
        self.waiting = False
        self.deadline = math.inf
        k = self.tick
        use: list[int] = []
        for j in self.row.in_neighbours:
            if self._fresh(j):
                use.append(j)
                if j not in self.active:
                    self.active.add(j)
                    self.event("neighbour_rejoined", neighbour=j, tick=k)
            elif j in self.active:
                self.active.discard(j)
                nb = self.neighbours.get(j)
                self.event(
                    "neighbour_dropped",
                    neighbour=j,
                    tick=k,
                    last_heard=None if nb is None else nb.tick,
                )
        body = self.obs.body
        pose = np.asarray(body["pose"])
        r_vv = virtual_point(pose, self.alpha, self.beta)
        rhat = r_vv - self.r_now
        nbs = [self.neighbours[j] for j in use]
        leader = float(self.row.leader)
        r_dot: np.ndarray | None = None
        r_dot_n: np.ndarray | None = None
        if self.view is None:
            rhat_n = np.array([x.r_vv - x.r for x in nbs]).reshape(-1, 2)
            u_n = np.array([x.u for x in nbs]).reshape(-1, 2)
        else:
            # The law on the links that deliver or hold (the filter below still takes
            # every leader neighbour's current state, as the simulator's does).
            leader, rhat_n, u_n, r_dot, r_dot_n = self._team_inputs(k)

        est = np.zeros(2)
        est_v = np.zeros(2)
        off_theta, omega_t = 0.0, 0.0
        if self.row.leader:
            tgt = body["target"]
            assert self.meas_now is not None
            meas = self.meas_now
            off_theta, omega_t = tgt["theta"], tgt["omega"]
            est_v = np.asarray(tgt["v"])
            if self.estimated and self.track is not None:
                count = min(self.tracked, self.tracking.gain.shape[0]) - 1
                vel, heading, turn = kinematics(self.track, self.tracking.velocity_variance[count])
                est_v, off_theta, omega_t = np.asarray(vel), float(heading), float(turn)
            if self.filter_on:
                assert self.xc is not None
                fl = [
                    x
                    for j, x in zip(use, nbs, strict=True)
                    if j in self.row.leader_neighbours and x.xc is not None and x.meas is not None
                ]
                xc_n = np.array([x.xc for x in fl]).reshape(-1, 2)
                meas_n = np.array([x.meas for x in fl]).reshape(-1, 2)
                self.d_filter = leader_filter_rhs(self.filter_gain, self.xc, meas, xc_n, meas_n)
                est = self.xc
                if self.filter_velocity:
                    est_v = self.d_filter
            elif self.noisy:
                est = meas
            else:
                est = np.asarray(tgt["r"])
        c, s = math.cos(off_theta), math.sin(off_theta)
        off = np.array([self.alpha * c - self.beta * s, self.alpha * s + self.beta * c])
        r_vobj = est + off
        v_vobj = est_v + omega_t * np.array([-off[1], off[0]])
        if self.view is not None:
            # The estimate of the virtual target is held while the view of the target
            # delivers nothing (b_i drops after stale_ticks).
            if self.target_now:
                self.est_held = (r_vobj, v_vobj)
            else:
                r_vobj, v_vobj = self.est_held
        if self.config.resilient and rhat_n.shape[0]:
            u = self._resilient_input(leader, rhat, r_vobj, v_vobj, rhat_n, u_n)
        else:
            u = vehicle_sampled_input(
                self.row.gain, leader, rhat, r_vobj, v_vobj, rhat_n, u_n, r_dot, r_dot_n
            )
        if self.safety is not None:
            u = self._safe_input(u, pose, body["proximity"], self.here)
        v, omega = inverse_input(u, pose[2], self.alpha, self.beta)
        v, omega = saturate(np.asarray(v), np.asarray(omega), self.v_max, self.omega_max)
        if not self.here:
            # Absent (lost, or not yet joined): the vehicle holds still.
            u, v, omega = np.zeros(2), np.zeros(()), np.zeros(())
        self.u_last = u
        cmd: dict[str, Any] = {
            "v": float(v),
            "omega": float(omega),
            "u": u.tolist(),
            "R": self.r_now.tolist(),
        }
        if self.xc is not None:
            cmd["xc"] = self.xc.tolist()
        if self.meas_now is not None:
            cmd["meas"] = self.meas_now.tolist()
        self.send("cmd", self.row.vehicle, k, self.obs.t, cmd)
        self.ticks_computed += 1

    def _resilient_input(
        self,
        leader: float,
        rhat: np.ndarray,
        r_vobj: np.ndarray,
        v_vobj: np.ndarray,
        rhat_n: np.ndarray,
        u_n: np.ndarray,
    ) -> np.ndarray:
        r"""The sampled law with W-MSR: per coordinate c, neighbour j enters (14)-(15)
        through :math:`z_j = k_i \hat r_{j,c} + u^{k-1}_{j,c}`; the F largest of them
        above the agent's own :math:`k_i \hat r_{i,c} + u^{k-1}_{i,c}` and the F smallest
        below it are dropped (:func:`msr_keep`), and the law is
        :func:`encircle.control.vehicle_sampled_input` over the others."""
        k, f = self.row.gain, self.config.resilient
        u = np.zeros(2)
        for c in range(2):
            z = k * rhat_n[:, c] + u_n[:, c]
            keep = msr_keep(z, k * rhat[c] + self.u_last[c], f)
            row = vehicle_sampled_input(k, leader, rhat, r_vobj, v_vobj, rhat_n[keep], u_n[keep])
            u[c] = row[c]
        return u

    # ------------------------------------------------------- the safety filter
    def _safety_setup(self, plan: Plan) -> None:
        """The safety filter's constants, those of the sampled kernels (distances tightened
        for the held inputs, gain 1 / T_s, the QP's speed caps), and the escape state."""
        self.safety = safety_group(plan, exact=False) if plan.scenario.safety.enabled else None
        if self.safety is not None:
            # Load the compiled QP and cell list now, before the agent reports ready: the
            # first tick must not wait for them (a lock-step world would time it out).
            filter_inputs(np.eye(2), np.zeros((2, 2)), distance=0.5, sensing_radius=2.0)
        self.stalls = 0
        self.escaping = 0
        self.infeasible = 0
        self.constrained = 0

    def _safe_input(
        self, u: np.ndarray, pose: np.ndarray, prox: dict[str, Any], here: bool = True
    ) -> np.ndarray:
        r"""Vehicle i's input through the safety filter, from its proximity report.

        The same QP as :func:`encircle.simulate` in sampled mode: one pair share per
        sensed vehicle (their virtual points from the reported poses, by increasing
        number), the true target, the obstacles and the speed caps, solved by
        :func:`encircle.safety.filter_inputs` (its row of the vehicle itself), a nominal
        turned by the deadlock escape while it lasts; then the escape's update
        (:func:`encircle.safety.escape_update`), which takes effect at the next tick. An
        absent vehicle (``here`` false, a changing team) holds still, and its escape sees
        the zero input it applies, as the kernels' does.
        """
        sf = self.safety
        assert sf is not None
        own = virtual_point(pose, self.alpha, self.beta)
        others = [np.asarray(x["pose"]) for x in prox["vehicles"]]
        pts = np.vstack(
            [own[None], *(virtual_point(p, self.alpha, self.beta)[None] for p in others)]
        )
        heads = np.array([pose[2], *(p[2] for p in others)])
        nom = np.zeros_like(pts)
        nom[0] = u
        tr, tv = np.asarray(prox["target_r"]), np.asarray(prox["target_v"])
        escaping = np.zeros(len(pts), dtype=bool)
        escaping[0] = bool(self.escaping and sf.escape)
        out, status = filter_inputs(
            pts, nom, distance=sf.d_pair, sensing_radius=math.sqrt(sf.sensing2), gamma=sf.gamma,
            target=tr, target_velocity=tv, target_distance=sf.d_target, obstacles=sf.obs,
            margin=0.0, headings=heads, offset=(self.alpha, self.beta), v_max=sf.vcap,
            omega_max=sf.wcap, escaping=escaping,
        )  # fmt: skip
        self.infeasible += int(status[0] == INFEASIBLE)
        self.constrained += int(status[0] != UNCHANGED)
        if sf.escape:
            self.stalls, self.escaping = escape_update(
                self.stalls, self.escaping, int(status[0]), (own[0], own[1]),
                (tr[0], tr[1], tv[0], tv[1]), (u[0], u[1]),
                (out[0, 0], out[0, 1]) if here else (0.0, 0.0),
                sf.stall_speed, sf.demand, sf.escape_steps,
            )  # fmt: skip
        return np.array(out[0])

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        out.update(
            vehicle=self.row.vehicle,
            boot=self.boot,
            ticks_computed=self.ticks_computed,
            last_tick=self.tick,
            waits_expired=self.waits_expired,
            faults=getattr(self.net, "counts", {}),
            isolated={str(j): why for j, why in self.isolated.items()},
        )
        if self.view is not None:
            out["links_down"] = self.view.links_down
        if self.safety is not None:
            out["safety_constrained"] = self.constrained
            out["safety_infeasible"] = self.infeasible
        return out
