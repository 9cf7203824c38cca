r"""A team that changes: graphs that switch, vehicles lost and joining, links that fail,
and the re-spacing of the enclosing angles (``docs/changing-teams.md``).

The paper's graph is fixed; here it is piecewise constant. The run is cut into
*epochs*, the intervals between the instants where the graph in force
(``[graph] edges``, then each ``[graph] schedule`` entry) or the membership
(``[[events]]``) changes. In an epoch the *active graph* is the graph in force,
together with the edges given by every vehicle that has joined, restricted to
the vehicles present (an edge touching an absent or lost vehicle is no edge).
Assumption 2 is checked on every epoch's active graph over the vehicles present.

Link failures are drawn once per trial from the trial's generator, after its
poses and noise (:func:`encircle.plan.draw_trials`): a Bernoulli draw per directed
link and controller tick in sampled mode (:func:`bernoulli_links`), a two-state
Markov chain per link on the step grid in exact mode (:func:`markov_links`).

Re-spacing (:func:`respace_profile`) moves the assigned angles :math:`a_i(t)` of
the vehicles present, after each change of membership, to even spacing
:math:`2\pi/n` in the order they hold round the circle, along the smooth step
:math:`a_i(t) = a_i^0 + \Delta_i\,s(\sigma)`, :math:`s(\sigma) = 3\sigma^2 - 2\sigma^3`,
:math:`\sigma = (t - t_e)/D`, so that :math:`a_i` and :math:`\dot a_i` (hence
:math:`R_i` of (16) and :math:`\dot R_i`) are continuous, with
:math:`D = \tfrac32 \max_i |\Delta_i| / \dot a_{max}` so that
:math:`|\dot a_i| \le \dot a_{max}` (``respace_rate``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .graph import reached_from_target

__all__ = [
    "SMOOTHSTEP_PEAK",
    "Epoch",
    "TeamEvent",
    "TeamParts",
    "bernoulli_links",
    "even_angles",
    "markov_links",
    "respace_profile",
    "team_epochs",
    "unreachable_intervals",
]

TWO_PI = 2.0 * math.pi
#: Largest slope of the smooth step s(sigma) = 3 sigma^2 - 2 sigma^3 on [0, 1].
SMOOTHSTEP_PEAK = 1.5


class TeamEvent(NamedTuple):
    """A change of membership (an ``[[events]]`` entry), vehicles indexed from 0."""

    time: float  # s
    lose: bool  # True: the vehicle is lost; False: it joins
    vehicle: int  # 0-based
    sources: np.ndarray  # (E,) int64: the joining vehicle's edges (empty for a loss)
    targets: np.ndarray  # (E,) int64


class TeamParts(NamedTuple):
    """The inputs of :func:`team_epochs` a scenario was checked with (internal indices)."""

    base: tuple[np.ndarray, np.ndarray]  # [graph] edges: (sources, targets), each (E,)
    schedule: list[tuple[float, np.ndarray, np.ndarray]]  # (time s, sources, targets)
    events: list[TeamEvent]  # in the order of [[events]]


class Epoch(NamedTuple):
    """An interval of constant graph and membership, from ``start`` to the next epoch's."""

    start: float  # s
    sources: np.ndarray  # (E,) int64: active edges, internal indices (target = N)
    targets: np.ndarray  # (E,) int64
    present: np.ndarray  # (N,) bool: the vehicles present
    where: str  # the key that starts it: graph.edges, graph.schedule[k] or events[k]

    def unreachable(self) -> np.ndarray:
        """0-based vehicles present that no directed path from the target reaches."""
        n = self.present.size
        reached = reached_from_target(n, self.sources, self.targets)
        return np.flatnonzero(self.present & ~reached)


def initially_present(n: int, events: Sequence[TeamEvent]) -> np.ndarray:
    """Vehicles present at t = 0: every vehicle whose first event is not a join, shape (N,)."""
    present = np.ones(n, dtype=bool)
    seen = np.zeros(n, dtype=bool)
    for ev in sorted(events, key=lambda e: e.time):
        if not seen[ev.vehicle]:
            seen[ev.vehicle] = True
            present[ev.vehicle] = ev.lose
    return present


def team_epochs(
    n: int,
    base: tuple[np.ndarray, np.ndarray],
    schedule: Sequence[tuple[float, np.ndarray, np.ndarray]],
    events: Sequence[TeamEvent],
    present: np.ndarray | None = None,
) -> list[Epoch]:
    """The epochs of a run, in time order (the first starts at t = 0).

    Parameters
    ----------
    n : int
        Vehicles ever present, N.
    base : (sources, targets)
        The graph of ``[graph] edges``, internal indices, each (E,).
    schedule : sequence of (time, sources, targets)
        Each entry's graph, in force from its time on (increasing times).
    events : sequence of TeamEvent
        Membership changes; at one instant the schedule applies first, then the
        events in their order. A membership inconsistency (a join of a vehicle
        present, a loss of one absent) is the caller's to refuse.
    present : numpy.ndarray, shape (N,) bool, optional
        The vehicles present at t = 0; default :func:`initially_present` of ``events``
        (given by whoever knows only the events so far, e.g. a runtime agent).
    """
    present = initially_present(n, events) if present is None else present.copy()
    graph = base
    joined: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    changes: list[tuple[float, int, int]] = [(t, 0, k) for k, (t, _, _) in enumerate(schedule)]
    changes += [(ev.time, 1, k) for k, ev in enumerate(events)]
    changes.sort()
    epochs = [_epoch(0.0, graph, joined, present, "graph.edges")]
    for t, kind, k in changes:
        if kind == 0:
            graph = (schedule[k][1], schedule[k][2])
            where = f"graph.schedule[{k}]"
        else:
            ev = events[k]
            present = present.copy()
            present[ev.vehicle] = not ev.lose
            if not ev.lose:
                joined[ev.vehicle] = (ev.sources, ev.targets)
            where = f"events[{k}]"
        epoch = _epoch(t, graph, joined, present, where)
        if epochs[-1].start == t:
            epochs[-1] = epoch
        else:
            epochs.append(epoch)
    return epochs


def _epoch(
    t: float,
    graph: tuple[np.ndarray, np.ndarray],
    joined: dict[int, tuple[np.ndarray, np.ndarray]],
    present: np.ndarray,
    where: str,
) -> Epoch:
    src = np.concatenate([graph[0], *(e[0] for e in joined.values())]).astype(np.int64)
    dst = np.concatenate([graph[1], *(e[1] for e in joined.values())]).astype(np.int64)
    # Each directed edge once (a join may repeat an edge of the graph in force).
    pairs = np.unique(np.stack([src, dst]), axis=1) if src.size else np.zeros((2, 0), np.int64)
    alive = np.append(present, True)  # the target is always there
    keep = alive[pairs[0]] & alive[pairs[1]]
    return Epoch(float(t), pairs[0][keep], pairs[1][keep], present.copy(), where)


def unreachable_intervals(
    epochs: Sequence[Epoch], duration: float
) -> list[tuple[int, float, float]]:
    """Every interval in which a present vehicle is unreachable from the target.

    Returns
    -------
    list of (vehicle, start, end)
        1-based vehicle, s, s; consecutive epochs of one vehicle are merged.
    """
    out: list[tuple[int, float, float]] = []
    open_: dict[int, float] = {}
    for k, ep in enumerate(epochs):
        end = epochs[k + 1].start if k + 1 < len(epochs) else duration
        bad = set(int(i) + 1 for i in ep.unreachable())
        for v in list(open_):
            if v not in bad:
                out.append((v, open_.pop(v), ep.start))
        for v in bad:
            open_.setdefault(v, ep.start)
        if k + 1 == len(epochs):
            out += [(v, s, end) for v, s in open_.items()]
    return sorted(out)


# ----------------------------------------------------------------- re-spacing
def even_angles(angles: np.ndarray) -> np.ndarray:
    r"""Evenly spaced angles in the order of ``angles`` round the circle, moved the least.

    The vehicles keep their cyclic order; the common rotation ``c`` of the even
    set :math:`c + 2\pi k/n` minimises :math:`\max_k |\Delta_k|` (the midrange of
    the offsets). Returns the new angles as ``angles + Delta`` (same unwrapping),
    shape (n,).
    """
    n = angles.size
    if n == 0:
        return angles.copy()
    wrapped = np.mod(angles, TWO_PI)
    order = np.argsort(wrapped, kind="stable")
    d = wrapped[order] - TWO_PI * np.arange(n) / n
    c = 0.5 * (d.max() + d.min())
    delta = np.empty(n)
    delta[order] = c - d
    return angles + delta


def respace_profile(
    times: np.ndarray,
    epochs: Sequence[Epoch],
    angles: np.ndarray,
    rate: float,
) -> tuple[np.ndarray, np.ndarray]:
    r"""The assigned angles :math:`a_i(t)` and their rates with re-spacing, on ``times``.

    At t = 0 the vehicles present take even angles at once (nothing moves yet);
    at each later change of membership the present vehicles (a joining one from
    its ``formation.angles`` value) move to even spacing along the smooth step of
    the module docstring. A change that comes while the angles still move starts
    from where they are (the rates then jump at that instant).

    Parameters
    ----------
    times : numpy.ndarray, shape (n_t,)
        s, increasing.
    epochs : sequence of Epoch
    angles : numpy.ndarray, shape (N,)
        ``formation.angles`` (or their default), rad.
    rate : float
        Largest rate of an angle, rad/s.

    Returns
    -------
    a, a_dot : numpy.ndarray, each shape (n_t, N)
        rad, rad/s.
    """
    n = angles.size
    a = np.broadcast_to(angles, (times.size, n)).copy()
    a_dot = np.zeros((times.size, n))
    cur = angles.astype(float).copy()
    first = epochs[0].present
    cur[first] = even_angles(cur[first])
    a[:] = cur
    prev = first
    for ep in epochs[1:]:
        if np.array_equal(ep.present, prev):
            continue
        joined = ep.present & ~prev
        cur[joined] = angles[joined]
        k0 = int(np.searchsorted(times, ep.start - 1e-9))
        # Where the angles are at the change (a move in progress is taken as it stands).
        if k0 > 0:
            cur[~joined] = a[k0 - 1, ~joined] + a_dot[k0 - 1, ~joined] * (ep.start - times[k0 - 1])
        sel = ep.present
        start = cur.copy()
        goal = start.copy()
        goal[sel] = even_angles(start[sel])
        delta = goal - start
        peak = float(np.max(np.abs(delta))) if delta.size else 0.0
        span = SMOOTHSTEP_PEAK * peak / rate
        tt = times[k0:]
        if span > 0:
            s = np.clip((tt - ep.start) / span, 0.0, 1.0)[:, None]
            a[k0:] = start + delta * (s * s * (3.0 - 2.0 * s))
            a_dot[k0:] = delta * (6.0 * s * (1.0 - s)) / span
        else:
            a[k0:] = start
            a_dot[k0:] = 0.0
        cur = goal
        prev = ep.present
    return a, a_dot


# ------------------------------------------------------------------ link draws
def bernoulli_links(rng: np.random.Generator, instants: int, loss: np.ndarray) -> np.ndarray:
    """Link states of sampled mode: link l is down at tick j with probability ``loss[l]``.

    One uniform per (tick, link), drawn as ``rng.random((instants, L))``.

    Returns
    -------
    numpy.ndarray of int8, shape (instants, L)
        1 where the link is up.
    """
    return (rng.random((instants, loss.size)) >= loss).astype(np.int8)


def markov_links(
    rng: np.random.Generator,
    instants: int,
    dt: float,
    up_time: np.ndarray,
    down_time: np.ndarray,
) -> np.ndarray:
    r"""Link states of exact mode: a two-state Markov chain per link on the step grid.

    Every link is up at t = 0. Between steps an up link goes down with probability
    :math:`1 - e^{-dt/T_{up}}` and a down link comes up with probability
    :math:`1 - e^{-dt/T_{down}}`, so the durations are the exponential ones of mean
    :math:`T_{up}`, :math:`T_{down}` seen on the grid (geometric). One uniform per
    (step, link), drawn as ``rng.random((instants - 1, L))``.

    Parameters
    ----------
    up_time, down_time : numpy.ndarray, shape (L,)
        Mean durations, s (``inf`` for a link that never fails).

    Returns
    -------
    numpy.ndarray of int8, shape (instants, L)
        1 where the link is up over the step that starts there.
    """
    fail = -np.expm1(-dt / up_time)
    repair = -np.expm1(-dt / down_time)
    u = rng.random((max(instants - 1, 0), up_time.size))
    up = np.empty((instants, up_time.size), dtype=np.int8)
    state = np.ones(up_time.size, dtype=bool)
    up[0] = 1
    for k in range(1, instants):
        state = np.where(state, u[k - 1] >= fail, u[k - 1] < repair)
        up[k] = state
    return up
