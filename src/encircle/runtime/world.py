r"""The world: plant and camera emulator, and the run's clock and log.

The world integrates the unicycles (4) exactly between commands
(:func:`encircle.vehicles.arc_step`, substeps of ``dt``) and the target,
holds each vehicle's latest command until the next one, and at every
controller tick publishes to each agent its pose and, to each leader, the
held noisy measurement (32) of the target (with the target's measured
velocity, heading and turn rate, Assumption 3); with the safety filter on, to
every agent the proximity sensor's report (:meth:`World._proximity`: the true
target and the vehicles within the sensing radius). It records everything on the
``dt`` grid in the layout of :class:`encircle.Result`.

Randomness is the simulator's, for the same seed: trial 0's generator
:func:`encircle.plan.draw_trials` draws the initial poses first, then the
measurement noise, so a lock-step, lossless run reproduces
:func:`encircle.simulate` in sampled mode.

Clocks
------
``lockstep``
    Virtual time. At tick k the world publishes the observations and waits
    until every vehicle's command of tick k has arrived or ``deadline``
    wall-clock seconds have passed, then integrates to tick k+1.
``realtime``
    Wall-clock time: step s happens at ``start + s dt``; a command takes
    effect at the first ``dt`` boundary after it arrives. A command of tick k
    not received by tick k+1 is a missed deadline.

Commands: every command is bounded before it is applied: speeds beyond the
vehicle's limits (or the configured hard limits, whichever is smaller) are
clipped and counted, and a command whose recorded vectors exceed
:data:`RECORD_BOUND` is refused. A leader's observation carries the filter
state of its last command, so that a restarted leader rejoins with it.

Dead agents: the world holds a vehicle's latest command for ``stale_ticks``
ticks, then stops the vehicle (``v = omega = 0``, a watchdog) until a new
command arrives; both transitions are logged.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING, Any

import numpy as np

from ..layout import POSE, TARGET_VARS, VEHICLE_VARS
from ..logs import LogWriter, frame_at
from ..plan import check_sampled_stability, draw_trials, epoch_index, make_plan, time_grid
from ..results import Result
from ..safety import neighbour_pairs
from ..scenario import Scenario
from ..targets import TargetState, virtual_target
from ..trig import sincos
from ..vehicles import arc_step, virtual_point
from .agent import check_supported
from .clock import NodeBase, NodeIO
from .config import RuntimeConfig
from .messages import Message, key
from .transport import GONE

if TYPE_CHECKING:
    pass

__all__ = ["RECORD_BOUND", "World", "result_from_log"]

#: Wall-clock pause between "all agents ready" and tick 0 (lets routes settle).
SETTLE = 0.2

#: Largest magnitude of a commanded vector (``u``, ``R``, ``xc``) the world records.
RECORD_BOUND = 1e6


class World(NodeBase):
    """The plant, the camera and the clock of a run (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    config : RuntimeConfig
    io : NodeIO
        Its transport, incarnation, log and (on a secured team) the world's keys.
    settle : float
        Pause after all agents are ready, s.
    """

    def __init__(
        self, scenario: Scenario, config: RuntimeConfig, io: NodeIO, settle: float = SETTLE
    ) -> None:
        check_supported(scenario)
        super().__init__(config.team, 0, io)
        sc = scenario
        plan = make_plan(sc)
        if not sc.allow_unstable:
            check_sampled_stability(plan)
        self.scenario = sc
        self.plan = plan
        self.config = config
        self.settle = settle
        self.seed = sc.seed if config.seed is None else int(config.seed)
        n = self.n = sc.vehicles.count
        grid = time_grid(sc)
        self.dt = grid.dt
        self.n_steps = n_steps = grid.n_steps
        self.sub = grid.sub
        self.time = grid.time
        self.ts = plan.target.evaluate(self.time)
        self.leaders = plan.leaders
        self.leader_slot = {int(v): p for p, v in enumerate(self.leaders)}

        # The simulator's draws, in the simulator's order (trial 0).
        self.sensor_period = grid.sensor_period
        draws = draw_trials(plan, grid, self.seed, 0, 1)
        self.pose = draws.state[0, :, POSE].copy()
        self.meas_all = np.array(draws.measurements[0])

        self.v = np.zeros(n)
        self.omega = np.zeros(n)
        self.u = np.zeros((n, 2))
        self.r = np.full((n, 2), np.nan)
        self.xc = np.full((n, 2), np.nan)
        self.cmd_tick = np.full(n, -1)
        self.stopped = np.zeros(n, dtype=bool)
        self.data: dict[str, np.ndarray] = {
            name: np.full((1, n_steps + 1, n), np.nan) for name in VEHICLE_VARS
        }
        for name in TARGET_VARS:
            self.data[name] = np.full(n_steps + 1, np.nan)
        self.filled = 0

        self.phase = "startup"
        self.ready: set[int] = set()
        self.t_start = 0.0
        self.run_start = math.inf
        self.step = 0
        self.tick = -1
        self.tick_meas = np.full((self.leaders.size, 2), np.nan)
        self.received: set[int] = set()
        self.deadline = math.inf
        self.obs_wall = 0.0
        self.missed = np.zeros(n, dtype=int)
        self.latency: list[float] = []
        self.overruns = 0
        self.wall_elapsed = 0.0
        vp = plan.vehicle
        self.v_limit = min(config.max_speed, math.inf if vp.v_max is None else vp.v_max)
        self.omega_limit = min(
            config.max_turn_rate, math.inf if vp.omega_max is None else vp.omega_max
        )
        self.clipped = np.zeros(n, dtype=int)
        self.meas_cmd = np.full((n, 2), np.nan)
        #: A changing team: the epoch in force at each step, the vehicles absent now (held
        #: still, whatever they command) and the membership report of the epoch in force.
        self.epoch_at = epoch_index(sc, grid) if sc.changing else None
        self.absent = np.zeros(n, dtype=bool)
        #: Vehicles two sources spoke for: stopped for the rest of the run.
        self.distrusted = np.zeros(n, dtype=bool)
        #: Vehicles whose agent's session is gone: not waited for.
        self.gone: set[int] = set()
        #: Lock-step ticks that ended at the deadline rather than with every command.
        self.deadline_waits = 0
        self.last_tick = n_steps // self.sub
        self.members: dict[str, Any] | None = None
        self.members_epoch = -1
        #: Logs written live, a frame per recorded step (``encircle world --rerun/--mcap``).
        self.logs: list[LogWriter] = []
        if sc.safety.enabled:
            self._proximity(0)  # load the compiled cell list before the run starts

    # -------------------------------------------------------------- node API
    def start(self, now: float) -> None:
        self._now = now
        self.t_start = now
        # One subscription per key a vehicle speaks on (not a wildcard): nothing else
        # reaches the world, and each key has its own rate limit in the transport.
        for i in range(1, self.n + 1):
            self.net.subscribe(key(self.team, "hello", i))
            self.net.subscribe(key(self.team, "cmd", i))
        self.net.announce(key(self.team, "alive", 0))
        for i in range(1, self.n + 1):
            # A killed agent is noticed when its session goes, not at the deadline.
            self.net.watch(key(self.team, "alive", i))
        self.event("started", vehicles=self.n, clock=self.config.clock, seed=self.seed)

    def handle(self, key_expr: str, payload: bytes, now: float) -> None:
        self._now = now
        if key_expr.startswith(GONE):
            self._on_gone(int(key_expr.rsplit("/", 1)[1]), now)
            return
        msg = self.accept(key_expr, payload)
        if msg is None:
            return
        if not 1 <= msg.src <= self.n:
            self.refuse("sender", key_expr, f"src {msg.src}")
            return
        if msg.type == "hello":
            if msg.body["ready"] and msg.src not in self.ready:
                self.ready.add(msg.src)
                if self.phase != "startup":
                    self.event("agent_hello", vehicle=msg.src, tick=self.tick)
        elif msg.type == "cmd":
            self._on_cmd(msg, now)

    def poll(self, now: float) -> float:
        self._now = now
        wake = self.net.flush(now)
        if self.phase == "startup":
            if len(self.ready) == self.n or now - self.t_start > self.config.startup_timeout:
                if len(self.ready) < self.n:
                    missing = sorted(set(range(1, self.n + 1)) - self.ready)
                    self.event("startup_timeout", missing=missing)
                self.phase = "settle"
                self.run_start = now + self.settle
            else:
                return min(wake, now + 0.05, self.t_start + self.config.startup_timeout)
        if self.phase == "settle":
            if now < self.run_start:
                return min(wake, self.run_start)
            self.phase = "run"
            self.event("run", ready=sorted(self.ready))
            if self.config.clock == "lockstep":
                self._begin_tick(now)
        if self.phase == "run":
            if self.config.clock == "lockstep":
                if now >= self.deadline:
                    self.deadline_waits += 1
                    self._finish_tick(now)
                wake = min(wake, self.deadline)
            else:
                wake = min(wake, self._realtime(now))
        return wake

    def ahead(self, msg: Message) -> bool:
        # A command answers an observation: it cannot be for a tick not yet begun.
        return msg.type == "cmd" and msg.tick > self.tick

    def ignores(self, src: int) -> bool:
        # A vehicle stopped for a conflict: its commands are not read.
        return src in self.conflicted

    def on_conflict(self, src: int) -> None:
        """Two sources speak for vehicle ``src``: which one is real cannot be told, so
        the vehicle is stopped (v = omega = 0) for the rest of the run and named."""
        super().on_conflict(src)
        if 1 <= src <= self.n and not self.distrusted[src - 1]:
            self.distrusted[src - 1] = True
            self.event("vehicle_stopped", vehicle=src, tick=self.tick, reason="conflict")

    # ------------------------------------------------------------- commands
    def _on_cmd(self, msg: Message, now: float) -> None:
        i = msg.src - 1
        if self.phase != "run":
            self.refuse("out_of_order", "cmd", f"tick {msg.tick}")
            return
        vectors = [*msg.body["u"], *msg.body["R"], *msg.body.get("xc", ())]
        if max(abs(x) for x in vectors) > RECORD_BOUND:
            self.refuse("bounds", "cmd", f"vehicle {msg.src}", msg.src)
            return
        if msg.src in self.conflicted:
            return  # stopped for the rest of the run (see on_conflict)
        self.gone.discard(msg.src)  # a restarted agent commands again
        if msg.tick == self.tick and msg.src not in self.received:
            self.received.add(msg.src)
            self.latency.append(now - self.obs_wall)
        if msg.tick > self.cmd_tick[i]:
            self._hold(msg)
        if self.config.clock == "lockstep" and self._all_in():
            self._finish_tick(now)

    def _all_in(self) -> bool:
        """Lock-step: every command of the tick is here, but those of the vehicles
        distrusted or whose agent is gone."""
        waiting = set(range(1, self.n + 1)) - self.received - self.conflicted - self.gone
        return not waiting

    def _on_gone(self, vehicle: int, now: float) -> None:
        """Agent ``vehicle``'s session is gone (killed): the tick does not wait for it
        (its vehicle is held, then stopped by the watchdog) until it commands again."""
        if 1 <= vehicle <= self.n and vehicle not in self.gone:
            self.gone.add(vehicle)
            self.event("agent_gone", vehicle=vehicle, tick=self.tick)
            if self.phase == "run" and self.config.clock == "lockstep" and self._all_in():
                self._finish_tick(now)

    def _hold(self, msg: Message) -> None:
        """Make ``msg`` the vehicle's held command (the newest one wins)."""
        i = msg.src - 1
        body = msg.body
        self.cmd_tick[i] = msg.tick
        v = min(max(body["v"], -self.v_limit), self.v_limit)
        omega = min(max(body["omega"], -self.omega_limit), self.omega_limit)
        if (v, omega) != (body["v"], body["omega"]):
            self.clipped[i] += 1
            if self.clipped[i] == 1:
                self.event("command_clipped", vehicle=msg.src, v=body["v"], omega=body["omega"])
        self.v[i] = v
        self.omega[i] = omega
        self.u[i] = body["u"]
        self.r[i] = body["R"]
        if "xc" in body:
            self.xc[i] = body["xc"]
        if "meas" in body:
            self.meas_cmd[i] = body["meas"]
        if self.stopped[i]:
            self.stopped[i] = False
            self.event("vehicle_resumed", vehicle=msg.src, tick=msg.tick)

    # ---------------------------------------------------------------- ticks
    def _begin_tick(self, now: float) -> None:
        s = self.step
        k = self.tick = s // self.sub
        t = float(self.time[s])
        self.received = set()
        self.tick_meas = self.meas_all[math.floor(t / self.sensor_period + 1e-9)]
        target = {
            "r": self.ts.r[s].tolist(),
            "v": self.ts.v[s].tolist(),
            "theta": float(self.ts.theta[s]),
            "omega": float(self.ts.omega[s]),
        }
        self.obs_wall = now
        self._membership(s)
        prox = self._proximity(s)
        for i in range(self.n):
            body: dict[str, Any] = {"pose": self.pose[i].tolist()}
            if prox is not None:
                body["proximity"] = prox[i]
            if self.members is not None:
                body["members"] = self.members
            slot = self.leader_slot.get(i)
            if slot is not None:
                body["meas"] = self.tick_meas[slot].tolist()
                body["target"] = target
                if np.isfinite(self.xc[i]).all():
                    body["xc"] = self.xc[i].tolist()
            self.send("obs", i + 1, k, t, body)
        self.send("clock", 0, k, t, {"done": False})
        self.deadline = now + self.config.deadline

    def _membership(self, s: int) -> None:
        """A changing team at step ``s``: who is absent, and what the camera reports.

        The report lists the vehicles absent at t = 0 and every loss and join of an
        epoch that has begun by now (:func:`encircle.plan.epoch_index`: an event takes
        effect at the first tick at or after its time), in the order
        :func:`encircle.teams.team_epochs` applies them; each agent rebuilds its
        membership from it (:class:`~encircle.runtime.team.TeamView`).
        """
        if self.epoch_at is None:
            return
        k = int(self.epoch_at[s])
        if k == self.members_epoch:
            return
        epochs = self.scenario.epochs
        self.members_epoch = k
        self.absent = ~epochs[k].present
        start = epochs[k].start
        parts = self.scenario.team_parts
        assert parts is not None
        done = sorted((ev.time, j) for j, ev in enumerate(parts.events) if ev.time <= start)
        changes = [
            {
                "time": parts.events[j].time,
                "vehicle": parts.events[j].vehicle + 1,
                "lose": parts.events[j].lose,
            }
            for _, j in done
        ]
        joining = [int(v) + 1 for v in np.flatnonzero(~epochs[0].present)]
        members = {"joining": joining, "changes": changes}
        if members != self.members:
            self.members = members
            absent = [int(v) + 1 for v in np.flatnonzero(self.absent)]
            self.event("membership", tick=self.tick, absent=absent)

    def _halted(self) -> np.ndarray:
        """Vehicles that do not move: stopped by the watchdog, absent, or distrusted."""
        return self.stopped | self.absent | self.distrusted

    def _proximity(self, s: int) -> list[dict[str, Any]] | None:
        r"""The proximity sensor's report to every vehicle at step ``s`` (the safety filter on).

        Vehicle i is told the true target position and velocity and, by increasing
        number, the pose and the virtual point's velocity
        :math:`B(\theta_j)[v_j, \omega_j]^T` (held command; zero when stopped) of every
        vehicle j whose virtual point is within the sensing radius of its own, the
        test of the kernels (:func:`encircle.safety.neighbour_pairs`). ``None`` with the
        filter off.
        """
        if not self.scenario.safety.enabled:
            return None
        vp = self.plan.vehicle
        vv = virtual_point(self.pose, vp.alpha, vp.beta)
        pi, pj = neighbour_pairs(vv, self.scenario.safety_limits.sensing_radius)
        halt = self._halted()
        v = np.where(halt, 0.0, self.v)
        om = np.where(halt, 0.0, self.omega)
        sn, c = sincos(self.pose[:, 2])
        vel = np.column_stack(
            [
                v * c - om * (vp.alpha * sn + vp.beta * c),
                v * sn + om * (vp.alpha * c - vp.beta * sn),
            ]
        )
        near: list[list[int]] = [[] for _ in range(self.n)]
        for i, j in zip(pi.tolist(), pj.tolist(), strict=True):
            near[i].append(j)
            near[j].append(i)
        target = {"target_r": self.ts.r[s].tolist(), "target_v": self.ts.v[s].tolist()}
        return [
            {
                **target,
                "vehicles": [
                    {"vehicle": j + 1, "pose": self.pose[j].tolist(), "velocity": vel[j].tolist()}
                    for j in sorted(near[i])
                ],
            }
            for i in range(self.n)
        ]

    def _close_tick(self) -> None:
        """Count the missed deadlines of the tick just ended."""
        for i in range(self.n):
            if i + 1 not in self.received and not self.distrusted[i]:
                self.missed[i] += 1

    def _finish_tick(self, now: float) -> None:
        """Lock-step: the tick's commands are in (or the deadline passed); integrate."""
        self.deadline = math.inf
        self._apply_watchdog()
        end = min(self.step + self.sub, self.n_steps + 1)
        while self.step < end:
            self._record(self.step)
            if self.step == self.n_steps:
                self._close_tick()
                self._finish(now)
                return
            self._arc()
            self.step += 1
        self._close_tick()
        self._begin_tick(now)

    def _apply_watchdog(self) -> None:
        for i in range(self.n):
            if not self.stopped[i] and self.tick - self.cmd_tick[i] > self.config.stale(
                self.scenario
            ):
                self.stopped[i] = True
                self.event(
                    "vehicle_stopped",
                    vehicle=i + 1,
                    tick=self.tick,
                    last_command=int(self.cmd_tick[i]),
                )

    def _realtime(self, now: float) -> float:
        """Real time: do every step that is due; return when the next one is."""
        while self.step <= self.n_steps:
            due = self.run_start + float(self.time[self.step])
            if now < due:
                return due
            if now - due > self.dt:
                self.overruns += 1
            if self.step % self.sub == 0:
                if self.tick >= 0:
                    self._close_tick()
                self._begin_tick(now)
                self._apply_watchdog()
            self._record(self.step)
            if self.step == self.n_steps:
                self._finish(now)
                return math.inf
            self._arc()
            self.step += 1
        return math.inf

    def _arc(self) -> None:
        halt = self._halted()
        v = np.where(halt, 0.0, self.v)
        omega = np.where(halt, 0.0, self.omega)
        self.pose = arc_step(self.pose, v, omega, self.dt)

    def _record(self, s: int) -> None:
        d = self.data
        plan = self.plan
        d["x"][0, s] = self.pose[:, 0]
        d["y"][0, s] = self.pose[:, 1]
        d["theta"][0, s] = self.pose[:, 2]
        halt = self._halted()
        d["v"][0, s] = np.where(halt, 0.0, self.v)
        d["omega"][0, s] = np.where(halt, 0.0, self.omega)
        u = np.where(halt[:, None], 0.0, self.u)
        d["u_x"][0, s] = u[:, 0]
        d["u_y"][0, s] = u[:, 1]
        vv = virtual_point(self.pose, plan.vehicle.alpha, plan.vehicle.beta)
        d["x_vv"][0, s] = vv[:, 0]
        d["y_vv"][0, s] = vv[:, 1]
        d["R_x"][0, s] = self.r[:, 0]
        d["R_y"][0, s] = self.r[:, 1]
        lead = self.leaders
        # The measurement a leader used this tick (held while its view of the target is
        # down), from its command; the camera's until that command is here.
        mine = (self.cmd_tick[lead] == self.tick)[:, None] & np.isfinite(self.meas_cmd[lead])
        meas = np.where(mine, self.meas_cmd[lead], self.tick_meas)
        d["meas_x"][0, s, lead] = meas[:, 0]
        d["meas_y"][0, s, lead] = meas[:, 1]
        if plan.filter_on:
            d["filter_x"][0, s, lead] = self.xc[lead, 0]
            d["filter_y"][0, s, lead] = self.xc[lead, 1]
        r = self.ts.r[s]
        th = float(self.ts.theta[s])
        st = TargetState(r[None], self.ts.v[s][None], np.array([th]), self.ts.omega[s : s + 1])
        rv, _ = virtual_target(st, plan.vehicle.alpha, plan.vehicle.beta)
        d["target_x"][s], d["target_y"][s] = r
        d["target_theta"][s] = th
        d["x_vobj"][s], d["y_vobj"][s] = rv[0]
        self.filled = s + 1
        if self.logs:
            frame = frame_at(
                self.scenario,
                float(self.time[s]),
                self.pose.copy(),
                vv,
                np.array([r[0], r[1], th]),
                rv[0].copy(),
                np.column_stack([d["filter_x"][0, s], d["filter_y"][0, s]]),
            )
            for log in self.logs:
                log.write(frame)

    def _finish(self, now: float) -> None:
        self.phase = "finished"
        self.wall_elapsed = now - self.run_start
        for _ in range(3):
            self.send("clock", 0, self.tick, float(self.time[-1]), {"done": True})
        self.event("finished", ticks=self.tick + 1, wall=round(self.wall_elapsed, 3))
        self.done = True

    # -------------------------------------------------------------- outputs
    def result(self) -> Result:
        """The run as a :class:`encircle.Result` (partial if it did not finish)."""
        return result_from_log(self.scenario, self.seed, self.time, self.data, self.filled)

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        lat = np.asarray(self.latency)
        out.update(
            clock=self.config.clock,
            seed=self.seed,
            ticks=self.tick + 1,
            steps_recorded=self.filled,
            complete=self.phase == "finished",
            wall_elapsed=self.wall_elapsed,
            missed_deadlines={str(i + 1): int(c) for i, c in enumerate(self.missed)},
            overruns=self.overruns,
            deadline_waits=self.deadline_waits,
            commands_clipped={str(i + 1): int(c) for i, c in enumerate(self.clipped)},
            latency_count=int(lat.size),
            latency_p50=float(np.percentile(lat, 50)) if lat.size else None,
            latency_p99=float(np.percentile(lat, 99)) if lat.size else None,
            latency_max=float(lat.max()) if lat.size else None,
        )
        return out

    def save_log(self, path: str) -> None:
        """The recorded arrays and time as an ``.npz`` (read by :func:`load_log`).

        Written to a temporary file and renamed, so that a world killed while
        saving leaves the previous record intact.
        """
        tmp = f"{path}.partial"
        with open(tmp, "wb") as fh:
            np.savez(fh, time=self.time, filled=self.filled, seed=self.seed, **self.data)  # type: ignore[arg-type]
        os.replace(tmp, path)


def result_from_log(
    scenario: Scenario, seed: int, time: np.ndarray, data: dict[str, np.ndarray], filled: int
) -> Result:
    """Build a :class:`encircle.Result` from a world log, truncated to what was recorded."""
    n_t = time.size
    if filled >= n_t:
        return Result(scenario, seed, 0, time, dict(data))
    cut = {k: (v[:, :filled] if v.ndim == 3 else v[:filled]) for k, v in data.items()}
    return Result(
        scenario, seed, 0, time[:filled], cut, complete=False, message="the world stopped early"
    )


def load_log(scenario: Scenario, path: str) -> Result:
    """Read a world log written by :meth:`World.save_log`."""
    with np.load(path) as z:
        data = {name: z[name] for name in (*VEHICLE_VARS, *TARGET_VARS)}
        return result_from_log(scenario, int(z["seed"]), z["time"], data, int(z["filled"]))
