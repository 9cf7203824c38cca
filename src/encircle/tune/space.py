r"""The search space of a tune and the analysis' verdict on every candidate.

Tunable parameters (:data:`TUNABLE`) are key paths of the scenario. Each has a
default range derived from the scenario by the analysis, for a margin m
(:data:`DEFAULT_MARGIN`):

``vehicles.gain`` (one gain k for every vehicle, 1/s, log scale)
    Sampled mode: the gains whose sampled loop has a spectral radius at most
    1 - m at the scenario's :math:`T_s` (the ends of that set, found on a log grid
    up to the stability limit and refined by bisection). The tick-to-tick map
    depends on :math:`T_s K` only (scaling its second block row by :math:`T_s` is a
    similarity), so the stability limit is :math:`k_0 T_s^*(k_0) / T_s` with
    :math:`T_s^*` of :func:`~encircle.max_stable_sample_period`. Exact mode:
    :math:`[k_0/10, 10 k_0]`, capped at (1 - m) times the RK4 step's limit
    :math:`k\,dt = ` :data:`RK4_REAL_LIMIT`.
``filter.gain`` (:math:`k_c`, 1/s, log scale)
    Sampled mode: the gains with :math:`\rho(I - T_s k_c F) \le 1 - m` (for a real
    spectrum of F, :math:`[m/(T_s\lambda_{min}), (2 - m)/(T_s\lambda_{max})]`). Exact
    mode: :math:`[k_{c,0}/10, 10 k_{c,0}]`, capped at (1 - m) times the RK4 limit
    :math:`k_c\lambda_{max}(F)\,dt = ` :data:`RK4_REAL_LIMIT`.
``sample_period`` (:math:`T_s`, s, a whole multiple of dt; sampled mode only)
    The multiples of dt, up to a twentieth of the run, at which both the loop and
    (when on) the Euler filter have radii at most 1 - m at the scenario's gains:
    from the first to the last.

A range given by the user replaces the default (``vehicles.gain=0.1:2``).

The analysis judges each candidate before any simulation (:func:`judge`), with
constraint values that are feasible when at most 0 (Optuna's convention):

``loop_radius``
    Sampled mode: the sampled loop's spectral radius at :math:`T_s` minus
    :math:`1 - m`. Exact mode: the continuous loop decays at rate :math:`k_i` for
    every positive gain (:mod:`encircle.control`), and the only limit is the RK4
    step's: :math:`\max_i k_i\,dt /` :data:`RK4_REAL_LIMIT` minus :math:`1 - m`.
``filter_radius`` (filter on)
    Sampled mode: :math:`\rho(I - T_s k_c F) - (1 - m)`; exact mode:
    :math:`k_c\max|\lambda(F)|\,dt /` :data:`RK4_REAL_LIMIT` minus :math:`1 - m`.
``assumption2``
    The number of graphs of the run (every epoch of a schedule or a changing
    team) with a vehicle the target does not reach (0 with ``graph.allow_unrooted``,
    which accepts them).
``speed`` (``vehicles.v_max`` or ``vehicles.omega_max`` set)
    The steady-state demand on the virtual point, the target's largest speed
    :math:`\nu` plus three standard deviations of the estimate's noise passed by
    the gain, :math:`\nu + 3 k \sigma` (:math:`\sigma` the filter's predicted
    noise RMS, or :math:`\sqrt{\operatorname{tr} W}` with the filter off), over
    :math:`v_{max}` and, divided by :math:`|\alpha|`, over
    :math:`\omega_{max}`: the larger ratio minus 1.

A candidate whose scenario does not validate (the safety filter's circle, a
period that is not a multiple of dt, ...) is infeasible with the validation's
line as its reason.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control import max_stable_sample_period, sampled_spectral_radius
from ..errors import EncircleWarning, InputError
from ..filters import FilterOperators
from ..scenario import Scenario
from ..scenario.messages import did_you_mean

__all__ = [
    "DEFAULT_MARGIN",
    "RK4_REAL_LIMIT",
    "TUNABLE",
    "Parameter",
    "Space",
    "Verdict",
    "judge",
    "parse_params",
    "seed_points",
]

#: Default stability margin: every spectral radius at most 1 - margin.
DEFAULT_MARGIN = 0.05
#: Where RK4's stability region meets the negative real axis, :math:`|R(-x)| = 1`.
RK4_REAL_LIMIT = 2.785293563405282
#: The key paths a tune may vary.
TUNABLE = ("vehicles.gain", "filter.gain", "sample_period")
#: Width of the default gain ranges below their stability limit (a factor).
GAIN_DECADES = 50.0
#: Names of the constraints, in the order stored.
CONSTRAINTS = ("loop_radius", "filter_radius", "assumption2", "speed", "valid")


@dataclass(frozen=True)
class Parameter:
    """One tunable parameter and its range.

    Attributes
    ----------
    key : str
        Key path in the scenario (one of :data:`TUNABLE`).
    low, high : float
        The range, both ends included, in the key's unit.
    log : bool
        Sampled on a log scale.
    step : float or None
        The grid of a period (dt); None for a continuous value.
    origin : str
        How the range was found, in words.
    """

    key: str
    low: float
    high: float
    log: bool
    step: float | None = None
    origin: str = ""

    def value(self, x: float) -> float:
        """``x`` snapped to the parameter's grid (a period to a whole multiple of dt)."""
        if self.step is None:
            return float(x)
        m = max(1, round(x / self.step))
        return float(m * self.step)


@dataclass(frozen=True)
class Space:
    """The parameters of a tune, in the order given."""

    parameters: tuple[Parameter, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.parameters)

    def scenario(self, base: Scenario, values: Mapping[str, float]) -> Scenario:
        """``base`` with ``values`` (key path to value) set; validated."""
        updates: dict[str, Any] = {}
        for p in self.parameters:
            v = p.value(float(values[p.key]))
            if p.key == "vehicles.gain":
                updates[p.key] = v  # one gain for the whole team, even over a list
            else:
                updates[p.key] = v
        return base.replace(**updates)

    def grid(self, per_axis: int) -> list[dict[str, float]]:
        """A grid of ``per_axis`` points per parameter (log or linear), every combination."""
        axes = []
        for p in self.parameters:
            pts = (
                np.geomspace(p.low, p.high, per_axis)
                if p.log
                else np.linspace(p.low, p.high, per_axis)
            )
            axes.append([p.value(float(x)) for x in pts])
        mesh = np.meshgrid(*axes, indexing="ij")
        flat = [m.ravel() for m in mesh]
        return [
            {p.key: float(col[i]) for p, col in zip(self.parameters, flat, strict=True)}
            for i in range(flat[0].size)
        ]


def _stable_gain(sc: Scenario) -> float:
    """Largest common gain with a stable sampled loop at the scenario's T_s, 1/s."""
    k0 = float(np.min(sc.vehicles.gains))
    best = max_stable_sample_period(sc.network, k0)
    if best is None:
        return 1e3 * k0
    return k0 * best / sc.sample_period


def _lambda_max(sc: Scenario) -> float:
    ops = FilterOperators(sc.network, sc.filter.gain)
    return float(np.max(np.abs(ops.eigenvalues)))


def _feasible_interval(
    radius: Callable[[float], float], low: float, high: float, limit: float, points: int = 160
) -> tuple[float, float] | None:
    """The ends of the values x in [low, high] (log grid) with ``radius(x) <= limit``:
    from the first feasible grid point to the last, each end refined by bisection."""
    grid = np.geomspace(low, high, points)
    ok = np.array([radius(float(x)) <= limit for x in grid])
    if not ok.any():
        return None
    i, j = int(np.argmax(ok)), int(points - 1 - np.argmax(ok[::-1]))

    def refine(bad: float, good: float) -> float:
        for _ in range(40):
            mid = math.sqrt(bad * good)
            if radius(mid) <= limit:
                good = mid
            else:
                bad = mid
        return good

    lo = float(grid[i]) if i == 0 else refine(float(grid[i - 1]), float(grid[i]))
    hi = float(grid[j]) if j == points - 1 else refine(float(grid[j + 1]), float(grid[j]))
    return lo, hi


def default_parameter(sc: Scenario, key: str, margin: float = DEFAULT_MARGIN) -> Parameter:
    """The default range of ``key`` for ``sc`` (see the module docstring)."""
    sampled = sc.mode == "sampled"
    limit = 1.0 - margin
    period = sc.sample_period
    if key == "vehicles.gain":
        k0 = float(np.min(sc.vehicles.gains))
        if sampled:
            top = _stable_gain(sc)
            found = _feasible_interval(
                lambda k: sampled_spectral_radius(sc.network, k, period), top * 1e-3, top, limit
            )
            if found is None:
                return Parameter(
                    key, top / GAIN_DECADES, top, True, None, "no gain meets the margin"
                )
            why = f"the gains with a sampled-loop radius <= {limit:g} at T_s = {period:g} s"
            return Parameter(key, found[0], found[1], True, None, why)
        top = min(10.0 * k0, limit * RK4_REAL_LIMIT / sc.dt)
        return Parameter(
            key, min(k0 / 10.0, top / 10.0), top, True, None, f"k_0/10 to {top:.4g} 1/s"
        )
    if key == "filter.gain":
        kc = float(sc.filter.gain)
        ops = FilterOperators(sc.network, 1.0)
        if sampled:
            top = ops.euler_max_period() / period
            lam = ops.eigenvalues
            found = _feasible_interval(
                lambda g: float(np.max(np.abs(1.0 - period * g * lam))), top * 1e-3, top, limit
            )
            if found is None:
                return Parameter(
                    key, top / GAIN_DECADES, top, True, None, "no gain meets the margin"
                )
            why = f"the gains with an Euler-filter radius <= {limit:g} at T_s = {period:g} s"
            return Parameter(key, found[0], found[1], True, None, why)
        top = min(
            10.0 * kc, limit * RK4_REAL_LIMIT / (sc.dt * float(np.max(np.abs(ops.eigenvalues))))
        )
        return Parameter(
            key, min(kc / 10.0, top / 10.0), top, True, None, f"k_c/10 to {top:.4g} 1/s"
        )
    if key == "sample_period":
        if not sampled:
            raise InputError(
                "params", "got 'sample_period' with mode = 'exact', expected mode = 'sampled'"
            )
        filt = FilterOperators(sc.network, sc.filter.gain) if sc.filter.enabled else None
        count = max(1, min(2000, math.floor(sc.duration / 20.0 / sc.dt + 1e-9)))
        feasible = []
        for m in range(1, count + 1):
            t = m * sc.dt
            rho = sampled_spectral_radius(sc.network, sc.vehicles.gains, t)
            if filt is not None:
                rho = max(rho, filt.euler_spectral_radius(t))
            feasible.append(rho <= limit)
        ok = np.flatnonzero(feasible)
        if ok.size == 0:
            return Parameter(key, sc.dt, count * sc.dt, False, sc.dt, "no period meets the margin")
        lo, hi = int(ok[0]) + 1, int(ok[-1]) + 1
        if lo == hi:
            lo, hi = max(1, lo - 1), hi + 1
        why = f"the periods with radii <= {limit:g} at the scenario's gains"
        return Parameter(key, lo * sc.dt, hi * sc.dt, False, sc.dt, why)
    raise AssertionError(key)


def _range(text: str, key: str) -> tuple[float, float]:
    parts = text.split(":")
    where = f"params.{key}"
    try:
        if len(parts) != 2:
            raise ValueError
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(where, f"got {text!r}, expected a range LOW:HIGH such as 0.1:2") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise InputError(where, f"got {text!r}, expected finite ends")
    if not low < high:
        raise InputError(where, f"got the empty range {low:g}:{high:g}, expected LOW < HIGH")
    if low <= 0:
        raise InputError(where, f"got {low:g} as the low end, expected a value > 0")
    return low, high


def parse_params(
    sc: Scenario,
    params: Sequence[str] | Mapping[str, Any] | None,
    margin: float = DEFAULT_MARGIN,
) -> Space:
    """The space of ``params``: key paths, each optionally ``KEY=LOW:HIGH``, or a mapping
    of key to None (the default range) or ``[low, high]``.

    Default: the consensus gain k, and the filter gain k_c when the filter is on.

    Raises
    ------
    InputError
        One line naming the parameter: an unknown key (with a "did you mean"),
        a repeated one, an empty or malformed range, ``sample_period`` in exact mode.
    """
    items: list[tuple[str, tuple[float, float] | None]] = []
    if params is None:
        keys = ["vehicles.gain"] + (["filter.gain"] if sc.filter.enabled else [])
        items = [(k, None) for k in keys]
    elif isinstance(params, Mapping):
        for key, rng in params.items():
            if rng is None:
                items.append((str(key), None))
            else:
                if not isinstance(rng, Sequence) or isinstance(rng, str) or len(rng) != 2:
                    raise InputError(f"params.{key}", f"got {rng!r}, expected [low, high]")
                items.append((str(key), _range(f"{rng[0]}:{rng[1]}", str(key))))
    else:
        for entry in params:
            key, _, rng_text = str(entry).strip().partition("=")
            key = key.strip()
            items.append((key, _range(rng_text.strip(), key) if rng_text else None))
    if not items:
        raise InputError(
            "params", "got no parameter, expected at least one of " + ", ".join(TUNABLE)
        )
    seen: set[str] = set()
    out = []
    for key, rng in items:
        if key not in TUNABLE:
            hint = did_you_mean(key, TUNABLE, cutoff=0.5) or ";"
            raise InputError(
                "params", f"got unknown parameter {key!r}{hint} tunable: {', '.join(TUNABLE)}"
            )
        if key in seen:
            raise InputError("params", f"got {key!r} twice, expected each parameter once")
        seen.add(key)
        base = default_parameter(sc, key, margin)
        if rng is not None:
            low, high = rng
            if base.step is not None:
                low, high = base.value(low), base.value(high)
                if not low < high:
                    raise InputError(
                        f"params.{key}",
                        f"got a range with no two multiples of dt = {sc.dt:g} s, expected a "
                        "wider range",
                    )
            base = Parameter(key, low, high, base.log, base.step, "given")
        out.append(base)
    return Space(tuple(out))


# ------------------------------------------------------------------ the verdict
@dataclass(frozen=True)
class Verdict:
    """The analysis' judgement of one candidate.

    Attributes
    ----------
    constraints : dict of str to float
        Every constraint of :data:`CONSTRAINTS` (feasible when <= 0; NaN when
        it does not apply).
    reason : str or None
        Why the candidate is infeasible, in words; None when it is feasible.
    scenario : Scenario or None
        The candidate's scenario (None when it does not validate).
    """

    constraints: dict[str, float] = field(default_factory=dict)
    reason: str | None = None
    scenario: Scenario | None = None

    @property
    def feasible(self) -> bool:
        return self.reason is None

    def values(self) -> list[float]:
        """The constraints in :data:`CONSTRAINTS` order, NaN as 0 (Optuna's input)."""
        values = [self.constraints.get(name, math.nan) for name in CONSTRAINTS]
        return [0.0 if math.isnan(v) else float(v) for v in values]


def _noise_sigma(sc: Scenario) -> float:
    """Predicted steady-state noise RMS of a leader's estimate (filter on) or measurement, m."""
    cov = sc.covariance
    if not np.any(cov != 0):
        return 0.0
    if not sc.filter.enabled:
        return float(math.sqrt(np.trace(cov)))
    from ..analysis import filter_noise_rms

    ops = FilterOperators(sc.network, sc.filter.gain)
    if sc.mode == "exact":
        rms = filter_noise_rms(ops, cov, sc.sensor.period, sc.dt, "exact")
    else:
        period = max(sc.sensor.period, sc.sample_period)
        try:
            rms = filter_noise_rms(ops, cov, period, sc.sample_period, "euler")
        except InputError:
            return float(math.sqrt(np.trace(cov)))
    return float(np.max(rms))


def judge(sc: Scenario, margin: float = DEFAULT_MARGIN) -> Verdict:
    """The analysis' verdict on scenario ``sc`` (see the module docstring); no simulation."""
    limit = 1.0 - margin
    c: dict[str, float] = dict.fromkeys(CONSTRAINTS, math.nan)
    reasons: list[str] = []
    c["valid"] = 0.0
    gains = sc.vehicles.gains
    if sc.mode == "sampled":
        rho = sampled_spectral_radius(sc.network, gains, sc.sample_period)
        what = f"sampled loop spectral radius {rho:.4f} at T_s = {sc.sample_period:g} s"
    else:
        rho = float(np.max(sc.dt * np.asarray(gains))) / RK4_REAL_LIMIT
        what = f"RK4 step k dt at {rho:.4f} of its stability limit (dt = {sc.dt:g} s)"
    c["loop_radius"] = rho - limit
    if rho > limit:
        reasons.append(f"{what} > 1 - margin = {limit:g}")
    if sc.filter.enabled:
        ops = FilterOperators(sc.network, sc.filter.gain)
        if sc.mode == "sampled":
            frho = ops.euler_spectral_radius(sc.sample_period)
            what = f"Euler filter spectral radius {frho:.4f} at T_s = {sc.sample_period:g} s"
        else:
            lam = float(np.max(np.abs(ops.eigenvalues)))
            frho = sc.dt * sc.filter.gain * lam / RK4_REAL_LIMIT
            what = f"RK4 step k_c lambda dt at {frho:.4f} of its limit (dt = {sc.dt:g} s)"
        c["filter_radius"] = frho - limit
        if frho > limit:
            reasons.append(f"{what} > 1 - margin = {limit:g}")
    if sc.changing:
        broken = [e.unreachable().size > 0 for e in sc.epochs]
    else:
        broken = [len(sc.network.unreachable()) > 0]
    bad = 0 if sc.graph.allow_unrooted else sum(broken)
    c["assumption2"] = float(bad)
    if bad:
        reasons.append(f"{bad} graph(s) of the run break Assumption 2 (a vehicle not reached)")
    v_max, w_max = sc.vehicles.v_max, sc.vehicles.omega_max
    if v_max is not None or w_max is not None:
        nu = sc.build_target().max_speed(sc.duration)
        demand = nu + 3.0 * float(np.max(gains)) * _noise_sigma(sc)
        alpha = abs(sc.vehicles.offset[0])
        ratios = [demand / v_max] if v_max is not None else []
        if w_max is not None:
            ratios.append(demand / alpha / w_max)
        c["speed"] = max(ratios) - 1.0
        if c["speed"] > 0:
            reasons.append(
                f"steady-state speed demand nu + 3 k sigma = {demand:.4g} m/s exceeds the "
                "speed limits"
            )
    return Verdict(c, "; ".join(reasons) or None, sc)


def judge_values(
    base: Scenario, space: Space, values: Mapping[str, float], margin: float = DEFAULT_MARGIN
) -> Verdict:
    """:func:`judge` of ``base`` with ``values`` set; a scenario that does not validate is
    infeasible with its validation line as the reason."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EncircleWarning)
            sc = space.scenario(base, values)
    except InputError as exc:
        c = dict.fromkeys(CONSTRAINTS, math.nan)
        c["valid"] = 1.0
        return Verdict(c, f"invalid scenario: {exc}", None)
    return judge(sc, margin)


# ------------------------------------------------------------------ seed points
def _fastest_loop_gain(sc: Scenario, p: Parameter) -> float:
    """The common gain in ``p``'s range with the smallest sampled-loop spectral radius."""
    from scipy.optimize import minimize_scalar

    def rho(logk: float) -> float:
        return sampled_spectral_radius(sc.network, math.exp(logk), sc.sample_period)

    res = minimize_scalar(
        rho, bounds=(math.log(p.low), math.log(p.high)), method="bounded",
        options={"xatol": 1e-6},
    )  # fmt: skip
    return float(math.exp(res.x))


def seed_points(sc: Scenario, space: Space) -> list[tuple[str, dict[str, float]]]:
    r"""Candidates to evaluate first, each with its label.

    ``"analytic"`` (sampled mode, when a gain is tuned): the fastest filter gain
    :math:`k_c^* = 2 / (T_s(\lambda_{min}(F) + \lambda_{max}(F)))`, which minimises
    :math:`\max|1 - T_s k_c\lambda|` over a real spectrum of F (the classical fastest
    consensus step :math:`2/(\lambda_2 + \lambda_n)` of a Laplacian, here of F, whose
    spectrum is positive); and the common gain k that minimises the sampled loop's
    spectral radius (a bounded scalar search on the analysis alone). Then
    ``"original"``: the scenario's own values, when they lie in the ranges. The
    other parameters take the scenario's values (snapped into their ranges).
    """
    original = {
        "vehicles.gain": float(np.min(sc.vehicles.gains)),
        "filter.gain": float(sc.filter.gain),
        "sample_period": float(sc.sample_period),
    }
    base = {p.key: min(max(original[p.key], p.low), p.high) for p in space.parameters}
    out: list[tuple[str, dict[str, float]]] = []
    if sc.mode == "sampled":
        seed = dict(base)
        analytic = False
        period = seed.get("sample_period", sc.sample_period)
        for p in space.parameters:
            if p.key == "filter.gain" and sc.filter.enabled:
                vals = FilterOperators(sc.network, 1.0).eigenvalues
                if np.all(np.abs(vals.imag) <= 1e-12 * np.abs(vals).max()):
                    kc = 2.0 / (period * float(vals.real.min() + vals.real.max()))
                    seed[p.key] = min(max(kc, p.low), p.high)
                    analytic = True
            elif p.key == "vehicles.gain":
                at = sc.replace(sample_period=period) if period != sc.sample_period else sc
                seed[p.key] = _fastest_loop_gain(at, p)
                analytic = True
        if analytic:
            out.append(("analytic", seed))
    inside = all(
        p.low <= original[p.key] * (1 + 1e-12) and original[p.key] <= p.high * (1 + 1e-12)
        for p in space.parameters
    )
    if inside:
        out.append(("original", {p.key: original[p.key] for p in space.parameters}))
    return out
