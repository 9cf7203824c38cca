r"""A changing team at one agent: its links, their seeded failures, and the membership it observed.

What vehicle i knows before the run (the scenario): the union graph's row i (its
in-links, in the order of :func:`encircle.plan.link_count`), each scheduled graph,
the edges each newcomer brings, the formation angles and the re-spacing rule. What it
learns at run time: **who is on the field**, from the world's observations (the
camera: :class:`~encircle.runtime.messages.Members`, the vehicles absent at t = 0
and every loss and join so far). From that it rebuilds the run's epochs with the
simulator's own functions (:func:`encircle.teams.team_epochs`,
:func:`encircle.plan.epoch_index`) and, with ``formation.respace``, the re-spaced
circle (:func:`encircle.plan.respace_columns` of
:func:`encircle.teams.respace_profile`): no node assigns angles to another.

Link failures are the simulator's draws of trial 0
(:func:`encircle.plan.draw_trials`: poses, noise, then :func:`encircle.plan.draw_links`),
applied by the receiver: link l of row i (a neighbour's state, or the leader's view of
the target) delivers at tick k when it is an edge of the epoch in force, drawn up, and
its message of that tick arrived. The sampled mode's hold follows
(:func:`encircle.kernels.teams.link_weight`): a link that delivers has age 0; one that
is in the graph but delivers nothing ages by a tick; one out of the graph is gone at
once; a link is in the law while its age is at most ``stale_ticks``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..graph import csr
from ..plan import Plan, TimeGrid, draw_trials, epoch_index, respace_columns
from ..teams import Epoch, TeamEvent, team_epochs

__all__ = ["TeamView"]

_NONE = np.zeros(0, dtype=np.int64)


class TeamView:
    """Vehicle ``vehicle``'s view of a changing team (see the module docstring).

    Parameters
    ----------
    plan : Plan
        The run's setup (its union graph numbers the links).
    grid : TimeGrid
    vehicle : int
        1-based.
    seed : int
        The run's seed (the world's: trial 0 of it).
    stale : int
        Ticks a link may deliver nothing and stay in the law.

    Attributes
    ----------
    senders : numpy.ndarray of int64, shape (d,)
        0-based in-neighbours of the union graph, in link order.
    epochs : list of Epoch
        The run's epochs as far as the observed membership goes.
    """

    def __init__(self, plan: Plan, grid: TimeGrid, vehicle: int, seed: int, stale: int) -> None:
        sc = plan.scenario
        parts = sc.team_parts
        assert parts is not None, "a team that does not change"
        self.plan, self.grid, self.stale = plan, grid, stale
        self.n = n = plan.n
        self.i = i = vehicle - 1
        adj = csr(plan.law.adjacency)
        lo, hi = int(adj.ptr[i]), int(adj.ptr[i + 1])
        self.senders = adj.idx[lo:hi].copy()
        # Row i's links: its in-edges (entries lo..hi of the union's CSR), then its view
        # of the target (link E + i).
        cols = [*range(lo, hi), int(adj.ptr[n]) + i]
        links = draw_trials(plan, grid, seed, 0, 1).links
        self.up: np.ndarray | None = None if links is None else links[0][:, cols]
        self.age = np.full(len(cols), stale + 1, dtype=np.int64)
        self.base, self.schedule = parts.base, parts.schedule
        self.joins = {ev.vehicle: (ev.sources, ev.targets) for ev in parts.events if not ev.lose}
        self.respace = sc.formation.respace
        self.seen: Any = None
        self.epochs: list[Epoch] = []
        self.epoch_at = np.zeros(grid.n_steps + 1, dtype=np.int64)
        self.table: np.ndarray | None = None
        self.links_down = 0

    # ------------------------------------------------------------ membership
    def observe(self, members: dict[str, Any]) -> bool:
        """Take the membership an observation reports; True when it changed what is known.

        ``members``: the observation's ``members`` (:class:`~.messages.Members` as JSON).
        """
        key = (tuple(members["joining"]), tuple(tuple(c.values()) for c in members["changes"]))
        if key == self.seen:
            return False
        self.seen = key
        n = self.n
        present = np.ones(n, dtype=bool)
        for v in members["joining"]:
            if 1 <= v <= n:
                present[v - 1] = False
        events = []
        for c in members["changes"]:
            v = int(c["vehicle"]) - 1
            if not 0 <= v < n:
                continue
            src, dst = (_NONE, _NONE) if c["lose"] else self.joins.get(v, (_NONE, _NONE))
            events.append(TeamEvent(float(c["time"]), bool(c["lose"]), v, src, dst))
        self.epochs = team_epochs(n, self.base, self.schedule, events, present=present)
        self.epoch_at = epoch_index(self.plan.scenario, self.grid, self.epochs)
        if self.respace:
            self.table = respace_columns(self.plan, self.grid.time, self.epochs)
        return True

    def epoch(self, step: int) -> Epoch:
        """The epoch in force at ``step`` (of those known)."""
        return self.epochs[int(self.epoch_at[step])]

    def present(self, step: int) -> np.ndarray:
        """The vehicles present at ``step``, shape (N,) bool."""
        return self.epoch(step).present

    # ----------------------------------------------------------------- links
    def in_graph(self, step: int) -> tuple[np.ndarray, bool]:
        """Which in-links, and whether the view of the target, are edges of the epoch in
        force at ``step``: (shape (d,) bool, bool)."""
        ep = self.epoch(step)
        src = ep.sources[ep.targets == self.i]
        return np.isin(self.senders, src), bool(np.any(src == self.n))

    def deliver(
        self, tick: int, lanes: np.ndarray | slice, on: np.ndarray, arrived: np.ndarray
    ) -> np.ndarray:
        """Age the links ``lanes`` (indices of row i's links) at ``tick``; return which
        of them deliver now (shape like ``on``).

        ``on``: they are edges of the epoch in force; ``arrived``: their message of this
        tick is here.
        """
        up = np.ones_like(on) if self.up is None else self.up[tick, lanes] != 0
        now = on & up & arrived
        gone = self.stale + 1
        age = self.age[lanes]
        self.age[lanes] = np.where(now, 0, np.where(on, np.minimum(age + 1, gone), gone))
        self.links_down += int(np.count_nonzero(on & ~up))
        return now

    def weights(self, lanes: np.ndarray | slice) -> np.ndarray:
        """Which of the links ``lanes`` are in the law now (age at most ``stale``)."""
        return self.age[lanes] <= self.stale

    # ------------------------------------------------------------ the circle
    def position(self, step: int, vehicle: int) -> tuple[np.ndarray, np.ndarray]:
        """R_j and its rate R_j' of (0-based) ``vehicle`` at ``step``, m and m/s, each (2,)."""
        assert self.table is not None
        row = self.table[step, 4 * vehicle : 4 * vehicle + 4]
        return row[:2].copy(), row[2:].copy()
