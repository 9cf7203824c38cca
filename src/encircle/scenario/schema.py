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
from ..graph import TARGET, Graph
from ..noise import covariance_matrix
from ..safety import check_distance, default_distance, formation_feasibility, sampled_form
from ..targets import CircleTarget, LineTarget, RampTarget, Target, WaypointsTarget
from .messages import scenario_error
from .paths import set_path
from .toml import check_nesting, dumps_toml

TWO_PI = 2.0 * math.pi


class _Spec(BaseModel):
    model_config = ConfigDict(
        extra="forbid", frozen=True, strict=True, allow_inf_nan=False, validate_default=True
    )


Pair = Annotated[list[float], Field(min_length=2, max_length=2)]

#: Largest team: beyond it no run, analysis or graph fits in a machine's memory.
MAX_VEHICLES = 1_000_000
#: Largest gain k_i or k_c, 1/s: a larger one makes every step map overflow to inf.
MAX_GAIN = 1e6


def is_multiple(a: float, b: float) -> bool:
    """Whether ``a = m b`` for a whole number ``m >= 1``, up to a relative round-off of 1e-9."""
    ratio = a / b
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

    count: int = Field(6, ge=2, le=MAX_VEHICLES)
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


class GraphSpec(_Spec):
    """Edges ``[from, to]``: ``to`` receives ``from``'s information."""

    edges: list[list[int | str]] | None = None
    undirected: bool = False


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


def safety_limits(spec: SafetySpec, offset: list[float]) -> SafetyLimits:
    r"""The safety distances with their defaults: :math:`d = 2(\rho + |r_d|)` unless set
    (a smaller value refused by :func:`~encircle.safety.check_distance`), :math:`d_0 = d`
    (the target treated as a body of the vehicles' size), the sensing radius
    :data:`SENSING_DISTANCES` d, the obstacle margin :math:`\mu = \rho + |r_d|`."""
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
    seed: int = Field(0, ge=0)
    vehicles: VehiclesSpec = VehiclesSpec()
    formation: FormationSpec = FormationSpec()
    target: TargetSpec = LineSpec()
    graph: GraphSpec = GraphSpec()
    filter: FilterSpec = FilterSpec()
    sensor: SensorSpec = SensorSpec()
    safety: SafetySpec = SafetySpec()
    obstacles: list[ObstacleSpec] = []

    _graph: Graph = PrivateAttr()

    def __init__(self, **data: Any) -> None:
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
        self._graph = Graph.from_edges(n, edges, undirected=undirected)
        return self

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
        return safety_limits(self.safety, self.vehicles.offset)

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
        """Measurement covariance W, m^2, shape (2, 2)."""
        return covariance_matrix(self.sensor.covariance, "sensor.covariance")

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
