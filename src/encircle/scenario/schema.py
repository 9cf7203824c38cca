"""The scenario schema: every parameter of a run, validated and frozen.

A :class:`Scenario` is built from a mapping with the same shape as a TOML
scenario file (see ``docs/scenario-reference.md``). Validation is strict:
unknown keys are refused with a "did you mean", wrong types and values are
refused with the key path, the value and what was expected, always as one
:class:`~encircle.ScenarioError` line (see :mod:`encircle.scenario.messages`).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, NamedTuple

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from ..errors import ScenarioError
from ..graph import TARGET, Graph, edge_arrays
from ..noise import covariance_matrix
from ..safety import check_distance, default_distance, formation_feasibility, sampled_form
from ..targets import CircleTarget, LineTarget, RampTarget, Target, WaypointsTarget
from ..teams import Epoch, TeamEvent, TeamParts, team_epochs
from .messages import scenario_error
from .paths import set_path
from .toml import check_nesting, dumps_toml

TWO_PI = 2.0 * math.pi


class _Spec(BaseModel):
    model_config = ConfigDict(
        extra="forbid", frozen=True, strict=True, allow_inf_nan=False, validate_default=True
    )


Pair = Annotated[list[float], Field(min_length=2, max_length=2)]

#: Vehicles of a scenario that does not say.
DEFAULT_VEHICLES = 6
#: Largest team: beyond it no run, analysis or graph fits in a machine's memory.
MAX_VEHICLES = 1_000_000
#: Largest root seed: 128 bits, the entropy NumPy's SeedSequence keeps by default.
MAX_SEED = 2**128 - 1
#: Largest gain k_i or k_c, 1/s: a larger one makes every step map overflow to inf.
MAX_GAIN = 1e6
#: Most epochs x (union edges + vehicles) of a changing team (its masks are int8 tables).
MAX_EPOCH_CELLS = 100_000_000
#: Largest team whose graph may change in exact mode (a dense M^-1 is refactored per change).
MAX_CHANGING_EXACT = 300


#: Most steps of a run, duration / dt: beyond 2^53 the step numbers k of t_k = k dt
#: are no longer exact in double precision (and duration / dt may overflow to inf).
MAX_STEPS = 2.0**53


#: Most ``[[obstacles]]``: each is checked against the circle at every path sample,
#: and the safety filter's half-planes of every vehicle scan them at every step.
MAX_OBSTACLES = 1_000
#: Most ``[[events]]`` (and at most two per vehicle: a join and a loss), and most
#: ``[[graph.schedule]]`` entries: each starts an epoch of the changing team, whose
#: reachability is checked and whose masks the compiled law holds.
MAX_EVENTS = 1_000
MAX_SCHEDULE = 1_000
#: The caps of the arrays of tables of a scenario file, by table, checked on its text.
ITEM_CAPS = {
    "obstacles": (MAX_OBSTACLES, "obstacles"),
    "events": (MAX_EVENTS, "events"),
    "graph.schedule": (MAX_SCHEDULE, "schedule entries"),
}
#: Most waypoints of a ``waypoints`` target.
MAX_WAYPOINTS = 100_000
#: Most edges of one edge list (``[graph] edges``, a schedule entry's, a join's).
MAX_EDGES = 10 * MAX_VEHICLES


def _check_lengths(data: Any) -> None:
    """Refuse a list of the scenario longer than its cap, from its length alone.

    Called on the raw mapping before anything else reads it (the nesting walk, the
    validation of each item, the epochs), so that a list of millions of items is
    refused in microseconds and with no memory beyond what the caller holds.
    """
    if not isinstance(data, dict):
        return

    def table(node: Any, key: str) -> Any:
        return node.get(key) if isinstance(node, dict) else None

    graph, target, vehicles = (table(data, k) for k in ("graph", "target", "vehicles"))
    given = isinstance(vehicles, dict) and "count" in vehicles
    count = table(vehicles, "count") if given else DEFAULT_VEHICLES
    events = table(data, "events")
    schedule = table(graph, "schedule")
    caps: list[tuple[str, Any, int, str]] = [
        ("obstacles", table(data, "obstacles"), MAX_OBSTACLES, "obstacles"),
        ("events", events, MAX_EVENTS, "events"),
        ("graph.schedule", schedule, MAX_SCHEDULE, "schedule entries"),
        ("target.points", table(target, "points"), MAX_WAYPOINTS, "waypoints"),
        ("graph.edges", table(graph, "edges"), MAX_EDGES, "edges"),
    ]

    def check(caps: list[tuple[str, Any, int, str]]) -> None:
        for path, value, cap, what in caps:
            if isinstance(value, list) and len(value) > cap:
                raise ScenarioError(path, f"got {len(value):,} {what}, expected at most {cap:,}")

    check(caps)
    # The lists inside the items, once the number of items is known to be bounded.
    check(
        [
            (f"graph.schedule[{k}].edges", table(entry, "edges"), MAX_EDGES, "edges")
            for k, entry in enumerate(schedule if isinstance(schedule, list) else [])
        ]
        + [
            (f"events[{k}].edges", table(event, "edges"), MAX_EDGES, "edges")
            for k, event in enumerate(events if isinstance(events, list) else [])
        ]
    )
    is_count = isinstance(count, int) and not isinstance(count, bool)
    if isinstance(events, list) and is_count and len(events) > 2 * count:
        raise ScenarioError(
            "events",
            f"got {len(events):,} events for {count:,} vehicles, expected at most two per "
            "vehicle (a vehicle joins at most once and, once lost, stays lost)",
        )


def is_multiple(a: float, b: float) -> bool:
    """Whether ``a = m b`` for a whole number ``m >= 1``, up to a relative round-off of 1e-9.

    False when ``a / b`` overflows (a subnormal ``b``).
    """
    ratio = a / b
    if not math.isfinite(ratio):
        return False
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio) and round(ratio) >= 1


def _check_gain(path: str, k: float) -> None:
    if not k > 0:
        raise ScenarioError(path, f"got {k}, expected k_i > 0")
    if k > MAX_GAIN:
        raise ScenarioError(path, f"got {k}, expected k_i <= {MAX_GAIN:g}")


class Region(_Spec):
    """Box from which initial poses are drawn uniformly, per trial."""

    x: Pair = [-4.0, 0.0]
    y: Pair = [-3.0, 3.0]
    theta: Pair = [0.0, TWO_PI]

    @model_validator(mode="after")
    def _ordered(self) -> Region:
        for name in ("x", "y", "theta"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ScenarioError(
                    f"vehicles.initial_region.{name}",
                    f"got [{lo}, {hi}], expected [low, high] with low <= high",
                )
        return self


class VehiclesSpec(_Spec):
    """The team: size, virtual-vehicle offset (6), gains of (14)-(15), initial poses."""

    count: int = Field(DEFAULT_VEHICLES, ge=2, le=MAX_VEHICLES)
    offset: Pair = [0.2, 0.0]
    gain: float | list[float] = 1.5
    initial_poses: list[Annotated[list[float], Field(min_length=3, max_length=3)]] | None = None
    initial_region: Region | None = None
    v_max: float | None = Field(None, gt=0)
    omega_max: float | None = Field(None, gt=0)

    @field_validator("offset")
    @classmethod
    def _alpha(cls, value: list[float]) -> list[float]:
        if value[0] == 0.0:
            raise ScenarioError(
                "vehicles.offset[0]",
                "got 0.0, expected alpha != 0 (B in eq. (8) is singular when alpha = 0)",
            )
        return value

    @model_validator(mode="after")
    def _lengths(self) -> VehiclesSpec:
        n = self.count
        if isinstance(self.gain, list):
            if len(self.gain) != n:
                raise ScenarioError(
                    "vehicles.gain",
                    f"got a list of {len(self.gain)} gains, expected one number or "
                    f"{n} (vehicles.count)",
                )
            for i, k in enumerate(self.gain):
                _check_gain(f"vehicles.gain[{i}]", k)
        else:
            _check_gain("vehicles.gain", self.gain)
        if self.initial_poses is not None:
            if len(self.initial_poses) != n:
                raise ScenarioError(
                    "vehicles.initial_poses",
                    f"got {len(self.initial_poses)} poses, expected {n} (vehicles.count) "
                    "rows [x, y, theta]",
                )
            if self.initial_region is not None:
                raise ScenarioError(
                    "vehicles.initial_region",
                    "got both initial_poses and initial_region, expected only one",
                )
        return self

    @property
    def gains(self) -> np.ndarray:
        """Per-vehicle gains :math:`k_i`, shape (N,)."""
        return np.broadcast_to(np.asarray(self.gain, dtype=float), (self.count,)).copy()


class FormationSpec(_Spec):
    """Enclosing positions: (16) or the speed-adaptive (25)-(26)."""

    kind: Literal["circle", "speed-adaptive"] = "circle"
    radius: float = Field(2.0, gt=0)
    angles: list[float] | None = None
    k_r: float = Field(10.0, ge=0)
    heading_rule: Literal["mean", "sum", "reference"] = "mean"
    speed_rule: Literal["mean", "sum", "reference"] = "mean"
    tau: float = Field(0.5, gt=0)
    rate: Literal["filtered", "zero"] = "filtered"
    respace: bool = False
    respace_rate: float = Field(0.05, gt=0, le=MAX_GAIN)


class LineSpec(_Spec):
    """Straight line at constant speed."""

    motion: Literal["line"] = "line"
    start: Pair = [0.0, 0.0]
    heading: float = 0.0
    speed: float = Field(0.06, ge=0)


class RampSpec(_Spec):
    """Straight line from rest, speed = acceleration * t (Case 2), held at ``max_speed`` if set."""

    motion: Literal["ramp"]
    start: Pair = [0.0, 0.0]
    heading: float = 0.0
    acceleration: float = Field(0.0012, ge=0)
    max_speed: float | None = Field(None, ge=0)


class CircleSpec(_Spec):
    """Counter-clockwise circle."""

    motion: Literal["circle"]
    center: Pair = [0.0, 0.0]
    radius: float = Field(5.0, gt=0)
    speed: float = Field(0.06, ge=0)
    phase: float = 0.0


class WaypointsSpec(_Spec):
    """Piecewise-linear path at constant speed."""

    motion: Literal["waypoints"]
    points: list[Pair] = Field(min_length=2)
    speed: float = Field(0.06, ge=0)
    loop: bool = False


TargetSpec = Annotated[
    LineSpec | RampSpec | CircleSpec | WaypointsSpec, Field(discriminator="motion")
]


class ScheduleEntry(_Spec):
    """A graph of the schedule: ``edges`` from ``time`` on (s)."""

    time: float
    edges: list[list[int | str]]


#: Largest stale_ticks (a bound on the hold of a silent link, in ticks).
MAX_STALE_TICKS = 1_000_000


class GraphSpec(_Spec):
    """Edges ``[from, to]``: ``to`` receives ``from``'s information; the changing graph."""

    edges: list[list[int | str]] | None = None
    undirected: bool = False
    schedule: list[ScheduleEntry] = []
    allow_unrooted: bool = False
    link_loss: float | None = Field(None, ge=0, lt=1)
    link_up_time: float | None = Field(None, gt=0)
    link_down_time: float | None = Field(None, gt=0)
    target_link_loss: float | None = Field(None, ge=0, lt=1)
    target_link_up_time: float | None = Field(None, gt=0)
    target_link_down_time: float | None = Field(None, gt=0)
    stale_ticks: int = Field(3, ge=1, le=MAX_STALE_TICKS)

    @property
    def link_failures(self) -> bool:
        """Whether any link-failure key is set."""
        keys = (
            self.link_loss,
            self.link_up_time,
            self.link_down_time,
            self.target_link_loss,
            self.target_link_up_time,
            self.target_link_down_time,
        )
        return any(k is not None for k in keys)


class EventSpec(_Spec):
    """A vehicle lost or joining at ``time`` (s); a join gives its pose and edges."""

    time: float
    kind: Literal["lose", "join"]
    vehicle: int
    pose: Annotated[list[float], Field(min_length=3, max_length=3)] | None = None
    edges: list[list[int | str]] | None = None


class FilterSpec(_Spec):
    """The consensus filter (34) on the leaders."""

    enabled: bool = False
    gain: float = Field(5.0, gt=0, le=MAX_GAIN)
    target_velocity: Literal["measured", "filter", "estimated"] = "measured"
    #: White-jerk density q of the leaders' Kalman filter (encircle.tracking), m^2/s^5.
    jerk_density: float = Field(1e-8, ge=0, le=1e6)


class SensorSpec(_Spec):
    """Leaders' target measurements (32): covariance W and sensor period."""

    # Any nested list reaches the validator so that a wrong shape gets its own message.
    covariance: float | list[list[float]] = 0.0
    period: float = Field(0.2, gt=0)

    @field_validator("covariance")
    @classmethod
    def _psd(cls, value: float | list[list[float]]) -> float | list[list[float]]:
        covariance_matrix(value, "sensor.covariance")
        return value


# ------------------------------------------------------------------ safety
#: Default sensing radius, in point distances d.
SENSING_DISTANCES = 3.0
#: Samples of the virtual target's path at which obstacles are checked against the circle.
PATH_SAMPLES = 201


class SafetySpec(_Spec):
    """The safety filter on the virtual points (``docs/safety.md``)."""

    enabled: bool = False
    robot_radius: float = Field(0.1, ge=0)
    distance: float | None = Field(None, gt=0)
    target_distance: float | None = Field(None, ge=0)
    sensing_radius: float | None = Field(None, gt=0)
    gamma: float = Field(1.0, gt=0)
    escape: bool = True
    body_metrics: bool = True


class ObstacleSpec(_Spec):
    """A static disc obstacle."""

    center: Pair
    radius: float = Field(gt=0)


class SafetyLimits(NamedTuple):
    """The resolved safety distances of a scenario (defaults filled in)."""

    robot_radius: float  # rho, m
    distance: float  # d between virtual points, m
    target_distance: float  # d_0 between a virtual point and the target, m
    sensing_radius: float  # m
    margin: float  # mu = rho + |r_d|, the obstacle margin, m
    gamma: float  # 1/s


def safety_limits(
    spec: SafetySpec,
    offset: list[float],
    sampled: tuple[float, float | None, float | None] | None = None,
) -> SafetyLimits:
    r"""The safety distances with their defaults: :math:`d = 2(\rho + |r_d|)` unless set
    (a smaller value refused by :func:`~encircle.safety.check_distance`), :math:`d_0 = d`
    (the target treated as a body of the vehicles' size), the sensing radius
    :data:`SENSING_DISTANCES` d, the obstacle margin :math:`\mu = \rho + |r_d|`.

    ``sampled``: :math:`(T_s, v_{max}, \omega_{max})` in sampled mode. A pair first
    sensed at a tick must still be at least the sampled form's :math:`d_2` apart, and
    over one hold two unsensed virtual points close by at most
    :math:`2 T_s \bar u`, :math:`\bar u = v_{cap} + \omega_{cap}|r_d|` the fastest a
    virtual point moves under the filter's caps (:math:`|u| = |B(\theta)[v, \omega]|
    \le |v| + |\omega||r_d|`, B of (8))
    (:func:`~encircle.safety.sampled_form`). So the sensing radius is at least
    :math:`d_2 + 2 T_s \bar u` while the filter is on: the default is raised to it, and
    a smaller explicit value is refused (with the filter off the radius only bounds the
    body metrics' pair search, and keeps its default).
    """
    rd = (offset[0], offset[1])
    d = check_distance(spec.distance, spec.robot_radius, rd)
    d0 = d if spec.target_distance is None else spec.target_distance
    sensing = SENSING_DISTANCES * d if spec.sensing_radius is None else spec.sensing_radius
    if sensing <= d:
        raise ScenarioError(
            "safety.sensing_radius",
            f"got {sensing!r}, expected more than the distance {d:g} m (a vehicle must "
            "sense every vehicle it could collide with)",
        )
    if sampled is not None and spec.enabled:
        period, v_max, omega_max = sampled
        rd_norm = math.hypot(*rd)
        # The pair distance d_2 does not depend on the target's departure.
        form = sampled_form(d, d0, rd_norm, period, v_max, omega_max, 0.0)
        closing = 2.0 * period * (form.v_cap + form.omega_cap * rd_norm)
        need = form.distance + closing
        if spec.sensing_radius is None:
            sensing = max(sensing, need)
        elif sensing < need:
            raise ScenarioError(
                "safety.sensing_radius",
                f"got {sensing!r}, expected at least {need:.4g} m in sampled mode: the "
                f"sampled distance d_2 = {form.distance:.4g} m plus the {closing:.4g} m two "
                f"vehicles can close in one hold of {period:g} s (a vehicle must sense "
                "every vehicle that could reach it before the next tick)",
            )
    if spec.enabled and not spec.body_metrics:
        raise ScenarioError(
            "safety.body_metrics",
            "got false, expected true while safety.enabled is true (the filter's "
            "guarantee is checked by the body metrics)",
        )
    margin = 0.5 * default_distance(spec.robot_radius, rd)
    return SafetyLimits(spec.robot_radius, d, d0, sensing, margin, spec.gamma)


def default_edges(n: int) -> list[list[int | str]]:
    """The default graph: leaders {1, 2} and an undirected ring 1-2-...-N-1."""
    edges: list[list[int | str]] = [[TARGET, 1], [TARGET, 2]]
    edges += [[i, i % n + 1] for i in range(1, n + 1)] if n > 2 else [[1, 2]]
    return edges


class Scenario(_Spec):
    """A complete, validated, frozen description of a run.

    Build it with :func:`load_scenario` (or ``Scenario(**mapping)``). The
    fields mirror the scenario file; see the scenario reference for units and
    the paper equation behind each key.
    """

    name: str = "custom"
    description: str = ""
    duration: float = Field(50.0, gt=0)
    dt: float = Field(0.01, gt=0)
    mode: Literal["exact", "sampled"] = "exact"
    sample_period: float = Field(0.2, gt=0)
    allow_unstable: bool = False
    seed: int = Field(0, ge=0, le=MAX_SEED)
    vehicles: VehiclesSpec = VehiclesSpec()
    formation: FormationSpec = FormationSpec()
    target: TargetSpec = LineSpec()
    graph: GraphSpec = GraphSpec()
    filter: FilterSpec = FilterSpec()
    sensor: SensorSpec = SensorSpec()
    safety: SafetySpec = SafetySpec()
    obstacles: list[ObstacleSpec] = []
    events: list[EventSpec] = []

    _graph: Graph = PrivateAttr()
    _cov: np.ndarray = PrivateAttr()
    _epochs: list[Epoch] = PrivateAttr(default_factory=list)
    _team_parts: TeamParts | None = PrivateAttr(default=None)

    def __init__(self, **data: Any) -> None:
        _check_lengths(data)
        check_nesting(data, "scenario")
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise scenario_error(exc, type(self), data) from None

    @model_validator(mode="before")
    @classmethod
    def _default_motion(cls, data: Any) -> Any:
        # A [target] table without `motion` is a straight line, the default model.
        if isinstance(data, dict) and isinstance(data.get("target"), dict):
            if "motion" not in data["target"]:
                data = {**data, "target": {"motion": "line", **data["target"]}}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        n = self.vehicles.count
        if self.dt > self.duration:
            raise ScenarioError(
                "dt", f"got {self.dt} s, expected at most duration = {self.duration} s"
            )
        if not self.duration / self.dt <= MAX_STEPS:
            raise ScenarioError(
                "dt",
                f"got {self.dt!r} s, expected a larger dt, at least duration / 2^53 = "
                f"{self.duration / MAX_STEPS:.3g} s (the steps of a run are counted exactly "
                "in double precision)",
            )
        if self.mode == "sampled":
            if self.sample_period > self.duration:
                raise ScenarioError(
                    "sample_period",
                    f"got {self.sample_period} s, expected at most duration = {self.duration} s",
                )
            if not is_multiple(self.sample_period, self.dt):
                raise ScenarioError(
                    "sample_period",
                    f"got {self.sample_period} s, expected a whole multiple of dt = {self.dt} s",
                )
        if self.filter.target_velocity == "estimated" and self.formation.kind != "circle":
            # (25)-(26) would still take the leaders' target heading from the truth.
            raise ScenarioError(
                "filter.target_velocity",
                f"got 'estimated' with formation.kind = {self.formation.kind!r}, expected "
                "formation.kind = 'circle' (the estimated heading is not used in (25)-(26))",
            )
        cov = covariance_matrix(self.sensor.covariance, "sensor.covariance")
        cov.setflags(write=False)
        self._cov = cov
        sensing = self.filter.enabled or np.any(self.covariance != 0)
        if sensing and self.sensor.period > self.duration:
            # One sample for the whole run: the filter and the noise would see no update.
            raise ScenarioError(
                "sensor.period",
                f"got {self.sensor.period} s, expected at most duration = {self.duration} s",
            )
        if sensing and not is_multiple(self.sensor.period, self.dt):
            raise ScenarioError(
                "sensor.period",
                f"got {self.sensor.period} s, expected a whole multiple of dt = {self.dt} s",
            )
        if self.formation.angles is not None and len(self.formation.angles) != n:
            raise ScenarioError(
                "formation.angles",
                f"got {len(self.formation.angles)} angles, expected {n} (vehicles.count)",
            )
        edges = self.graph.edges if self.graph.edges is not None else default_edges(n)
        undirected = self.graph.undirected if self.graph.edges is not None else True
        if self.changing:
            self._graph = self._changing_team(edges, undirected)
        else:
            self._graph = Graph.from_edges(n, edges, undirected=undirected)
        return self

    # ------------------------------------------------------------ a changing team
    @property
    def changing(self) -> bool:
        """Whether the team changes: a schedule, link failures, events or re-spacing."""
        g = self.graph
        return bool(g.schedule or self.events or g.link_failures or self.formation.respace)

    @property
    def epochs(self) -> list[Epoch]:
        """The run's epochs of constant graph and membership (:func:`encircle.teams.team_epochs`);
        empty for a team that does not change."""
        return self._epochs

    @property
    def team_parts(self) -> TeamParts | None:
        """What the epochs are made of (:func:`encircle.teams.team_epochs`): the graph of
        ``[graph] edges``, each schedule entry's (time, graph) and the events, internal
        indices; ``None`` for a team that does not change."""
        return self._team_parts

    def _changing_team(self, edges: list[list[int | str]], undirected: bool) -> Graph:
        """Check the keys of a changing team; the union of every graph of the run."""
        n = self.vehicles.count
        g = self.graph
        self._check_links()
        if self.formation.kind != "circle":
            raise ScenarioError(
                "formation.kind",
                f"got {self.formation.kind!r}, expected 'circle' with a changing team "
                "([graph] schedule, link failures, [[events]] or formation.respace)",
            )
        if self.filter.target_velocity == "estimated":
            raise ScenarioError(
                "filter.target_velocity",
                "got 'estimated' with a changing team, expected 'measured' or 'filter' (the "
                "leaders' Kalman estimates do not hold through a failed target link yet)",
            )
        if self.mode == "exact" and n > MAX_CHANGING_EXACT:
            raise ScenarioError(
                "vehicles.count",
                f"got {n}, expected at most {MAX_CHANGING_EXACT} vehicles for a changing team "
                "in exact mode (its M^-1 is refactored when the graph changes); use sampled mode",
            )
        base = edge_arrays(n, edges, undirected=undirected)
        schedule = []
        last = 0.0
        for k, entry in enumerate(g.schedule):
            here = f"graph.schedule[{k}]"
            self._check_time(f"{here}.time", entry.time)
            if k and entry.time <= last:
                raise ScenarioError(
                    f"{here}.time",
                    f"got {entry.time!r} s, expected a time after graph.schedule[{k - 1}].time "
                    f"= {last!r} s (increasing times)",
                )
            last = entry.time
            src, dst = edge_arrays(n, entry.edges, undirected=undirected, path=f"{here}.edges")
            schedule.append((entry.time, src, dst))
        events = self._team_events(undirected)
        epochs = team_epochs(n, base, schedule, events)
        self._team_parts = TeamParts(base, schedule, events)
        if not g.allow_unrooted:
            for ep in epochs:
                bad = ep.unreachable()
                if bad.size:
                    names = ", ".join(str(int(i) + 1) for i in bad)
                    key = f"{ep.where}.edges" if ep.where.startswith("graph.schedule") else ep.where
                    raise ScenarioError(
                        key,
                        f"leaves vehicle(s) {names} unreachable from the target from t = "
                        f"{ep.start:g} s; expected every vehicle present reachable by a directed "
                        "path (Assumption 2), or graph.allow_unrooted = true",
                    )
        self._epochs = epochs
        src = np.concatenate([base[0], *(s[1] for s in schedule), *(e.sources for e in events)])
        dst = np.concatenate([base[1], *(s[2] for s in schedule), *(e.targets for e in events)])
        # The union of the graphs, each edge once in its first place.
        _, first = np.unique(np.stack([src, dst]), axis=1, return_index=True)
        keep = np.sort(first)
        union = (src[keep], dst[keep])
        if len(epochs) * (keep.size + n) > MAX_EPOCH_CELLS:
            raise ScenarioError(
                "graph.schedule",
                f"got {len(epochs)} epochs of a union graph of {keep.size} edges, expected "
                f"at most {MAX_EPOCH_CELLS:.0e} epoch-edges (the masks of the compiled law)",
            )
        try:
            return Graph(n, union[0], union[1])
        except ScenarioError as exc:
            raise ScenarioError(
                "graph.allow_unrooted",
                f"got true, but {exc.detail}; expected every vehicle reached in some "
                "graph of the run",
            ) from None

    def _check_time(self, path: str, t: float) -> None:
        if not 0.0 < t < self.duration:
            raise ScenarioError(
                path,
                f"got {t!r} s, expected a time inside the run, 0 < t < duration = "
                f"{self.duration!r} s",
            )

    def _team_events(self, undirected: bool) -> list[TeamEvent]:
        """The ``[[events]]`` checked (times, vehicles, membership) as :class:`TeamEvent`."""
        n = self.vehicles.count
        events: list[TeamEvent] = []
        for k, ev in enumerate(self.events):
            here = f"events[{k}]"
            self._check_time(f"{here}.time", ev.time)
            if not 1 <= ev.vehicle <= n:
                raise ScenarioError(
                    f"{here}.vehicle",
                    f"got {ev.vehicle!r}, expected a vehicle number 1..{n} (vehicles.count "
                    "counts every vehicle ever present)",
                )
            no = np.zeros(0, dtype=np.int64)
            if ev.kind == "join":
                for key in ("pose", "edges"):
                    if getattr(ev, key) is None:
                        raise ScenarioError(
                            f"{here}.{key}", f"is not set, expected the {key} of a joining vehicle"
                        )
                src, dst = edge_arrays(
                    n, ev.edges or [], undirected=undirected, path=f"{here}.edges"
                )
                events.append(TeamEvent(ev.time, False, ev.vehicle - 1, src, dst))
            else:
                for key in ("pose", "edges"):
                    if getattr(ev, key) is not None:
                        raise ScenarioError(
                            f"{here}.{key}",
                            f"got {getattr(ev, key)!r}, expected no {key} for a lost vehicle",
                        )
                events.append(TeamEvent(ev.time, True, ev.vehicle - 1, no, no))
        present = np.ones(n, dtype=bool)
        seen = np.zeros(n, dtype=bool)
        lost = np.zeros(n, dtype=bool)
        for k in sorted(range(len(events)), key=lambda j: events[j].time):
            te = events[k]
            i = te.vehicle
            if not seen[i]:
                seen[i] = True
                present[i] = te.lose
            if te.lose and not present[i]:
                raise ScenarioError(
                    f"events[{k}].vehicle",
                    f"got vehicle {i + 1}, which is not present at t = {te.time:g} s; expected "
                    "the loss of a present vehicle",
                )
            if not te.lose and present[i]:
                raise ScenarioError(
                    f"events[{k}].vehicle",
                    f"got vehicle {i + 1}, which is present at t = {te.time:g} s; expected the "
                    "join of a vehicle absent from the start",
                )
            if not te.lose and lost[i]:
                raise ScenarioError(
                    f"events[{k}].vehicle",
                    f"got vehicle {i + 1}, which was lost before t = {te.time:g} s; expected "
                    "the join of a vehicle absent from the start (a lost vehicle stays lost; "
                    "give the newcomer its own number)",
                )
            lost[i] |= te.lose
            present[i] = not te.lose
        return events

    def _check_links(self) -> None:
        """The link keys of the run's mode only; exact-mode durations given in pairs."""
        g = self.graph
        sampled = ("link_loss", "target_link_loss")
        exact = ("link_up_time", "link_down_time", "target_link_up_time", "target_link_down_time")
        wrong, right = (exact, "link_loss") if self.mode == "sampled" else (sampled, "link_up_time")
        for key in wrong:
            if getattr(g, key) is not None:
                raise ScenarioError(
                    f"graph.{key}",
                    f"got {getattr(g, key)!r} with mode = {self.mode!r}, expected graph.{right} "
                    "and its kin in this mode (link_loss is for sampled mode, the up and down "
                    "times for exact mode)",
                )
        if self.mode == "exact":
            for prefix in ("", "target_"):
                up = getattr(g, f"{prefix}link_up_time")
                down = getattr(g, f"{prefix}link_down_time")
                if (up is None) != (down is None):
                    missing = f"{prefix}link_down_time" if down is None else f"{prefix}link_up_time"
                    raise ScenarioError(
                        f"graph.{missing}",
                        f"is not set, expected graph.{prefix}link_up_time and "
                        f"graph.{prefix}link_down_time together",
                    )

    @model_validator(mode="after")
    def _safe(self) -> Scenario:
        # The safety keys are resolved (and a too small distance refused) even with the
        # filter off: robot_radius also sets the collisions metric.
        lim = self.safety_limits
        if self.safety.enabled:
            self._check_safe_formation(lim)
            if self.vehicles.initial_poses is not None:
                self._check_safe_poses(lim)
        return self

    def _check_safe_formation(self, lim: SafetyLimits) -> None:
        report = self.safety_feasibility()
        if not report["feasible"]:
            reasons = report["reasons"]
            assert isinstance(reasons, list)
            raise ScenarioError(
                "formation.radius",
                f"got {self.formation.radius!r}, expected a circle that satisfies the safety "
                "constraints: " + "; ".join(reasons),
            )

    def safety_feasibility(self) -> dict[str, object]:
        """The enclosing circle against the safety constraints, for this team and run.

        :func:`~encircle.safety.formation_feasibility` with the resolved
        :attr:`safety_limits`: the smallest angular gap of the assigned angles
        (shrunk by :math:`e^{-k_r s}` at the target's top speed s for the
        speed-adaptive formation (25)), the obstacles at :data:`PATH_SAMPLES`
        samples of the virtual target's path and, in sampled mode, the distances
        of the sampled form the kernels use (:func:`~encircle.safety.sampled_form`).
        With the filter on, an infeasible circle is refused when the scenario is
        built; with it off this is what ``encircle check`` reports. The dict also
        gives ``enabled``.
        """
        lim = self.safety_limits
        fm = self.formation
        n = self.vehicles.count
        # Smallest angular gap between neighbours on the circle; the speed-adaptive
        # formation (25) shrinks every gap by exp(-k_r s) at the target's top speed s.
        a = np.sort(np.mod(self.angles, TWO_PI))
        gap = float(np.min(np.diff(np.append(a, a[0] + TWO_PI))))
        target = self.build_target()
        speed = target.max_speed(self.duration)
        if fm.kind == "speed-adaptive":
            gap *= math.exp(-fm.k_r * speed)
        path = target.evaluate(np.linspace(0.0, self.duration, PATH_SAMPLES))
        c, s = np.cos(path.theta), np.sin(path.theta)
        ax, by = self.vehicles.offset
        centers = path.r + np.column_stack([ax * c - by * s, ax * s + by * c])
        obstacles = np.array([[*o.center, o.radius] for o in self.obstacles]).reshape(-1, 3)
        # As a number of evenly spaced vehicles, so that the message reads 2 xi sin(pi/N).
        n_even: float = TWO_PI / gap if n > 1 else 1
        if abs(n_even - round(n_even)) <= 1e-9 * n_even:
            n_even = round(n_even)
        form = None
        if self.mode == "sampled":
            period = self.sample_period
            form = sampled_form(
                lim.distance,
                lim.target_distance,
                math.hypot(ax, by),
                period,
                self.vehicles.v_max,
                self.vehicles.omega_max,
                target.hold_departure(self.duration, period, self.dt),
            )
        report = formation_feasibility(
            fm.radius,
            n_even,
            lim.distance,
            lim.target_distance,
            (ax, by),
            obstacles,
            centers=centers,
            margin=lim.margin,
            speed=speed,
            gamma=lim.gamma,
            form=form,
        )
        return {"enabled": self.safety.enabled, **report}

    def _check_safe_poses(self, lim: SafetyLimits) -> None:
        poses = np.asarray(self.vehicles.initial_poses, dtype=float)
        ax, by = self.vehicles.offset
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        p = poses[:, :2] + np.column_stack([ax * c - by * s, ax * s + by * c])
        dist = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(dist, np.inf)
        i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        if dist[i, j] < lim.distance:
            raise ScenarioError(
                "vehicles.initial_poses",
                f"got vehicles {min(i, j) + 1} and {max(i, j) + 1} with virtual points "
                f"{dist[i, j]:.4g} m apart, expected at least safety.distance = "
                f"{lim.distance:g} m (outside the safe set)",
            )
        r0 = self.build_target().evaluate(np.zeros(1)).r[0]
        d0 = np.hypot(*(p - r0).T)
        k = int(np.argmin(d0))
        if d0[k] < lim.target_distance:
            raise ScenarioError(
                f"vehicles.initial_poses[{k}]",
                f"got vehicle {k + 1}'s virtual point {d0[k]:.4g} m from the target, expected "
                f"at least safety.target_distance = {lim.target_distance:g} m (inside the "
                "target's keep-out disc)",
            )

    @property
    def safety_limits(self) -> SafetyLimits:
        """The resolved safety distances (:func:`safety_limits`)."""
        sampled = None
        if self.mode == "sampled":
            sampled = (self.sample_period, self.vehicles.v_max, self.vehicles.omega_max)
        return safety_limits(self.safety, self.vehicles.offset, sampled)

    # ------------------------------------------------------------- built objects
    @property
    def network(self) -> Graph:
        """The validated information-exchange :class:`~encircle.Graph`."""
        return self._graph

    @property
    def angles(self) -> np.ndarray:
        """Assigned angles :math:`a_i`, rad, shape (N,)."""
        if self.formation.angles is not None:
            return np.asarray(self.formation.angles, dtype=float)
        return TWO_PI * np.arange(self.vehicles.count) / self.vehicles.count

    @property
    def covariance(self) -> np.ndarray:
        """Measurement covariance W, m^2, shape (2, 2) (read-only: made once, when the
        scenario is validated)."""
        return self._cov

    def build_target(self) -> Target:
        """The target motion model described by ``[target]``."""
        t = self.target
        if isinstance(t, LineSpec):
            return LineTarget((t.start[0], t.start[1]), t.heading, t.speed)
        if isinstance(t, RampSpec):
            return RampTarget((t.start[0], t.start[1]), t.heading, t.acceleration, t.max_speed)
        if isinstance(t, CircleSpec):
            return CircleTarget((t.center[0], t.center[1]), t.radius, t.speed, t.phase)
        return WaypointsTarget(tuple((p[0], p[1]) for p in t.points), t.speed, t.loop)

    def __eq__(self, other: object) -> bool:
        # The cached Graph compares by identity; scenarios are equal when their fields are.
        return isinstance(other, Scenario) and self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping of every field (defaults included) that rebuilds this scenario."""
        return self.model_dump(mode="python", exclude_none=True)

    def to_toml(self) -> str:
        """The resolved scenario (every key, defaults included) as TOML text.

        ``load_scenario`` of the text (through a file or ``tomllib.loads``)
        rebuilds an equal scenario; floats are written with ``repr`` so they
        round-trip exactly.
        """
        return dumps_toml(self.to_dict())

    def replace(self, **updates: Any) -> Scenario:
        """A copy with key-path updates, validated as a whole.

        Keys are key paths as in ``--set`` (:func:`~encircle.scenario.paths.set_path`):
        ``s.replace(**{"filter.gain": 2.0, "vehicles.offset[0]": 0.3})``.
        """
        data = self.to_dict()
        for key, value in updates.items():
            set_path(data, key, value)
        return Scenario(**data)
