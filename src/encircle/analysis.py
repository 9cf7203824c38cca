r"""Static analysis of a scenario: spectra, bounds, stability margins and the filter's response.

:func:`analyze` gathers, for one scenario, the numbers the paper's theory
predicts without simulating:

* the spectra of the Laplacian :math:`\mathcal{L}_{N+1}` (3) and of the
  grounded Laplacian :math:`M = L_f + \operatorname{diag}(b)` (docs/paper-notes.md,
  "The laws (14)-(15)"),
* the consensus filter's matrix :math:`F = I + \mathcal{D}_m + \mathcal{L}_m`
  of (35), its Gershgorin interval (37) and Lemma 1's radius (38)
  :math:`\epsilon = \nu\sqrt{m}/(k_c\lambda_{min}(F))`,
* the exact-mode convergence rate :math:`\min_i k_i` of :math:`\dot e = -K e`,
* the sampled loop's spectral radius and largest stable period,
* the forward-Euler filter's spectral radius :math:`\rho(I - T_s k_c F)` and limit,
* the steady-state RMS of the filter error caused by the measurement noise
  (held samples (32), exact linear-Gaussian propagation).

:class:`Analysis` is where these numbers are computed for every report:
``encircle check``, the reproduction report's analysis rows and the
``analysis`` section of ``metrics.json`` format the object :func:`analyze`
returns.

The filter's transfer function (36)

.. math:: H(s) = k_c\,[sI_{2m} + k_c F\otimes I_2]^{-1}(G\otimes I_2), \quad G = I + \mathcal{A}_m,

is available as a :mod:`control` state-space system
(:func:`filter_transfer_function`) and evaluated on a frequency grid by
:func:`filter_frequency_response`. :func:`simulate_filter` runs the filter
alone (no vehicles: the filter does not see them) exactly, for fast studies
of its error.
"""

from __future__ import annotations

import json
import math
import warnings
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import scipy.linalg as sla

from .control import max_stable_sample_period, sampled_spectral_radius
from .errors import EncircleWarning, ScenarioError, UnstableSettingError
from .filters import FilterOperators, epsilon_bound, gershgorin_interval
from .jsondata import to_json_data
from .metrics import FILTER_WINDOW
from .plan import RunSetup, draw_trials, make_plan, time_grid
from .scenario import Scenario, is_multiple, load_scenario
from .teams import unreachable_intervals

if TYPE_CHECKING:
    from collections.abc import Iterator, Mapping
    from pathlib import Path

    import control as ct

    from .graph import Graph
    from .targets import Target

__all__ = [
    "Analysis",
    "FilterFrequencyResponse",
    "FilterRun",
    "analyze",
    "filter_frequency_response",
    "filter_noise_rms",
    "filter_transfer_function",
    "simulate_filter",
]

Source = Scenario | FilterOperators | dict[str, Any] | str


# ----------------------------------------------------------------- helpers
def _sorted_eigenvalues(matrix: np.ndarray) -> np.ndarray:
    vals = np.linalg.eigvals(matrix)
    return vals[np.lexsort((vals.imag, vals.real))]


def _eig_json(vals: np.ndarray | None) -> list[float] | list[list[float]] | None:
    """Eigenvalues for JSON: a list of reals when all are real, else ``[re, im]`` pairs."""
    if vals is None:
        return None
    scale = max(1.0, float(np.max(np.abs(vals)))) if vals.size else 1.0
    if np.all(np.abs(vals.imag) <= 1e-10 * scale):
        return [float(v) for v in vals.real]
    return [[float(v.real), float(v.imag)] for v in vals]


def _eig_text(vals: np.ndarray | None, limit: int = 12) -> str:
    if vals is None:
        return "(not computed: too many vehicles)"
    items = _eig_json(vals[:limit])
    assert items is not None
    parts = [f"{v:.4g}" if isinstance(v, float) else f"{v[0]:.4g}{v[1]:+.4g}j" for v in items]
    more = f", ... ({vals.size} in all)" if vals.size > limit else ""
    return "[" + ", ".join(parts) + more + "]"


#: Teams above this many vehicles get the extreme eigenvalues of M and
#: L_(N+1) (:attr:`Analysis.eigenvalue_ranges`) instead of their full lists.
EIGENVALUE_LIST_LIMIT = 500


def _grounded_range(graph: Graph) -> list[float]:
    """Smallest and largest real part of the eigenvalues of M (sparse, two extreme ones).

    Lanczos when M is symmetric (an undirected vehicle graph): the largest
    directly, the smallest by shift-invert about 0 (M is nonsingular on a
    reachable graph); Arnoldi on the real parts otherwise.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    m = sp.csc_array(graph.grounded_laplacian)
    if (m - m.T).count_nonzero() == 0:
        top = spla.eigsh(m, k=1, which="LA", return_eigenvectors=False, tol=1e-10)
        low = spla.eigsh(m, k=1, sigma=0.0, which="LM", return_eigenvectors=False, tol=1e-10)
        return [float(low[0]), float(top[0])]
    right = spla.eigs(m, k=1, which="LR", return_eigenvectors=False, tol=1e-10)
    left = spla.eigs(m, k=1, sigma=0.0, which="LM", return_eigenvectors=False, tol=1e-10)
    return [float(left[0].real), float(right[0].real)]


def _operators(source: Source | Mapping[str, Any] | Path) -> FilterOperators:
    if isinstance(source, FilterOperators):
        return source
    sc = load_scenario(source)
    return FilterOperators(sc.network, sc.filter.gain)


# ------------------------------------------------------- predicted noise error
def _step_maps(
    ops: FilterOperators, step: float, method: Literal["exact", "euler"]
) -> tuple[np.ndarray, np.ndarray]:
    """Per-coordinate one-step maps ``x' = Phi x + Gamma r`` for an input held over ``step``.

    Exact: :math:`\\Phi = e^{-k_c F h}`, :math:`\\Gamma = F^{-1}(I - \\Phi)G`; Euler:
    :math:`\\Phi = I - h k_c F`, :math:`\\Gamma = h k_c G`.
    """
    f = ops.F.toarray()
    g = ops.G.toarray()
    if method == "exact":
        phi = sla.expm(-ops.gain * step * f)
        gam = np.linalg.solve(f, (np.eye(f.shape[0]) - phi) @ g)
    else:
        phi = np.eye(f.shape[0]) - step * ops.gain * f
        gam = step * ops.gain * g
    return phi, gam


def _powers(
    phi: np.ndarray, gam: np.ndarray, count: int
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    r"""The pairs :math:`(\Phi^j, \Gamma_j)` for ``j = 0 .. count - 1``.

    :math:`\Gamma_0 = 0` and :math:`\Gamma_{j+1} = \Phi\Gamma_j + \Gamma`.
    """
    phi_j, gam_j = np.eye(phi.shape[0]), np.zeros_like(phi)
    for _ in range(count):
        yield phi_j, gam_j
        gam_j = phi @ gam_j + gam
        phi_j = phi @ phi_j


def filter_noise_rms(
    ops: FilterOperators,
    covariance: np.ndarray,
    sensor_period: float,
    step: float,
    method: Literal["exact", "euler"] = "exact",
) -> np.ndarray:
    r"""Steady-state RMS of each leader's filter error caused by the noise, m.

    The noise :math:`w_i \sim N(0, W)` is drawn every ``sensor_period``
    :math:`T_p = p h` and held (32); the filter advances by the one-step maps
    :math:`x^{j+1} = \Phi x^j + \Gamma \tilde r^j` of step ``h`` (exact or
    Euler). Both coordinates see the same maps, so the error covariance is
    :math:`P \otimes W` with P (m, m) solving the Lyapunov equation at the
    sensor instants,
    :math:`P = \Phi^p P \Phi^{pT} + \Gamma_p\Gamma_p^T`,
    :math:`\Gamma_j = \sum_{i<j}\Phi^i\Gamma`. The returned value is the time
    average over one sensor period of :math:`\sqrt{\mathbb{E}\|x_i - r\|^2}`
    restricted to the noise, i.e. :math:`\sqrt{\bar P_{ii}\operatorname{tr} W}`.
    The deterministic lag from a moving target adds to this in quadrature
    (the noise has zero mean).

    Parameters
    ----------
    ops : FilterOperators
    covariance : numpy.ndarray, shape (2, 2)
        W, m^2.
    sensor_period : float
        :math:`T_p`, s; must be a whole multiple of ``step``.
    step : float
        h, s: ``dt`` in exact mode, the controller period in sampled mode.
    method : {"exact", "euler"}

    Returns
    -------
    numpy.ndarray, shape (m,)
    """
    ratio = sensor_period / step
    p = round(ratio)
    if p < 1 or abs(ratio - p) > 1e-9 * max(1.0, ratio):
        raise ScenarioError(
            "sensor.period", f"got {sensor_period} s, expected a whole multiple of {step} s"
        )
    phi, gam = _step_maps(ops, step, method)
    m = phi.shape[0]
    # The last of the powers, without keeping the others.
    big_phi, big_gam = deque(_powers(phi, gam, p + 1), maxlen=1)[0]
    if np.max(np.abs(np.linalg.eigvals(big_phi))) >= 1.0:
        return np.full(m, np.inf)
    base = sla.solve_discrete_lyapunov(big_phi, big_gam @ big_gam.T)
    mean = np.zeros((m, m))
    # The powers again rather than kept: memory stays (m, m) for any period ratio p.
    for phi_j, gam_j in _powers(phi, gam, p):
        mean += phi_j @ base @ phi_j.T + gam_j @ gam_j.T
    mean /= p
    return np.sqrt(np.clip(np.diag(mean), 0.0, None) * float(np.trace(covariance)))


# ----------------------------------------------------------------- Analysis
@dataclass(frozen=True, eq=False)
class Analysis:
    """What the theory says about a scenario, without simulating it.

    Build it with :func:`analyze`. ``str(analysis)`` (or :meth:`to_text`) is a
    readable report; :meth:`to_dict` / :meth:`to_json` give every number with
    its key (complex eigenvalues as ``[re, im]`` pairs, real ones as floats).

    Attributes
    ----------
    scenario : str
        Scenario name.
    mode : {"exact", "sampled"}
    leaders, followers : tuple of int
        1-based vehicle numbers.
    reachable : bool
        Every vehicle has a directed path from the target (Assumption 2).
    laplacian_eigenvalues : numpy.ndarray, shape (N+1,)
        Of :math:`\\mathcal{L}_{N+1}` (3), sorted by real part; ``None`` beyond
        :data:`EIGENVALUE_LIST_LIMIT` vehicles.
    grounded_laplacian_eigenvalues : numpy.ndarray, shape (N,)
        Of M; all have positive real part exactly when ``reachable``; ``None``
        beyond :data:`EIGENVALUE_LIST_LIMIT` vehicles.
    filter_enabled : bool
    filter_gain : float
        :math:`k_c`, 1/s.
    filter_eigenvalues : numpy.ndarray, shape (m,)
        Of :math:`F = I + \\mathcal{D}_m + \\mathcal{L}_m` on the leader graph.
    gershgorin_interval : (float, float)
        (37), :math:`[1 + d_{min}, 1 + 3 d_{max}]`.
    target_max_speed : float
        :math:`\\nu`, the target model's largest speed over the run, m/s.
    epsilon_bound : float
        (38), m.
    filter_rate : float
        :math:`k_c\\,\\mathrm{Re}\\,\\lambda_{min}(F)`, the filter's slowest decay rate, 1/s.
    convergence_rate : float
        :math:`\\min_i k_i`, the exact-mode rate of :math:`\\dot e = -Ke`, 1/s.
    sample_period : float
        :math:`T_s`, s (the scenario's, used in both modes for the sampled numbers).
    sampled_spectral_radius : float
        Of the sampled loop's tick-to-tick map at :math:`T_s`.
    max_stable_sample_period : float or None
        Largest stable :math:`T_s` for these gains and graph, s (None: unbounded).
    filter_euler_spectral_radius : float
        :math:`\\rho(I - T_s k_c F)` of the sampled (Euler) filter.
    filter_euler_max_period : float
        Largest stable period of the Euler filter, s.
    sensor_period : float
        s.
    covariance : numpy.ndarray, shape (2, 2)
        W, m^2.
    filter_noise_rms : float or None
        Predicted steady-state RMS (over leaders and time) of the filter error
        caused by the noise (:func:`filter_noise_rms`), m; None when it cannot
        be computed (a sampled setting with incommensurate periods).
    warnings : tuple of str
        Settings that run but that the analysis does not cover.
    eigenvalue_ranges : dict or None
        For teams beyond :data:`EIGENVALUE_LIST_LIMIT` vehicles, in place of
        the lists: ``[smallest, largest]`` real part of the eigenvalues of M
        (``"grounded_laplacian"``) and of :math:`\\mathcal{L}_{N+1}`
        (``"laplacian"``: the target's row of (3) is zero, so its eigenvalues
        are those of M and 0). ``None`` when the lists are given.
    safety : dict or None
        The safety feasibility of the formation circle for this team
        (:meth:`Scenario.safety_feasibility <encircle.Scenario.safety_feasibility>`):
        whether the filter is on, the form (continuous, or sampled with its
        tightened distances), the neighbour spacing :math:`2\\xi\\sin(\\pi/N)`
        against the distance, the target clearance :math:`\\xi - |r_d|` against
        the target distance, the share speed, the obstacles that cross the
        circle and the reasons it is infeasible. With the filter on, an
        infeasible circle is refused before any analysis; with it off, this
        says what turning it on would meet.
    unreachable_intervals : tuple of (int, float, float)
        A changing team with ``graph.allow_unrooted``: every interval (vehicle, start s,
        end s) in which a vehicle present is unreachable from the target
        (:func:`encircle.teams.unreachable_intervals`); empty otherwise. The spectra
        of a changing team are those of the union of its graphs.
    """

    scenario: str
    mode: str
    leaders: tuple[int, ...]
    followers: tuple[int, ...]
    reachable: bool
    laplacian_eigenvalues: np.ndarray | None
    grounded_laplacian_eigenvalues: np.ndarray | None
    filter_enabled: bool
    filter_gain: float
    filter_eigenvalues: np.ndarray
    gershgorin_interval: tuple[float, float]
    target_max_speed: float
    epsilon_bound: float
    filter_rate: float
    convergence_rate: float
    sample_period: float
    sampled_spectral_radius: float
    max_stable_sample_period: float | None
    filter_euler_spectral_radius: float
    filter_euler_max_period: float
    sensor_period: float
    covariance: np.ndarray
    filter_noise_rms: float | None
    warnings: tuple[str, ...] = field(default=())
    eigenvalue_ranges: dict[str, list[float]] | None = None
    safety: dict[str, Any] | None = None
    unreachable_intervals: tuple[tuple[int, float, float], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready mapping of every field."""
        return {
            "scenario": self.scenario,
            "mode": self.mode,
            "leaders": list(self.leaders),
            "followers": list(self.followers),
            "reachable": self.reachable,
            "laplacian_eigenvalues": _eig_json(self.laplacian_eigenvalues),
            "grounded_laplacian_eigenvalues": _eig_json(self.grounded_laplacian_eigenvalues),
            "filter_enabled": self.filter_enabled,
            "filter_gain": self.filter_gain,
            "filter_eigenvalues": _eig_json(self.filter_eigenvalues),
            "gershgorin_interval": list(self.gershgorin_interval),
            "target_max_speed": self.target_max_speed,
            "epsilon_bound": self.epsilon_bound,
            "filter_rate": self.filter_rate,
            "convergence_rate": self.convergence_rate,
            "sample_period": self.sample_period,
            "sampled_spectral_radius": self.sampled_spectral_radius,
            "max_stable_sample_period": self.max_stable_sample_period,
            "filter_euler_spectral_radius": self.filter_euler_spectral_radius,
            "filter_euler_max_period": self.filter_euler_max_period,
            "sensor_period": self.sensor_period,
            "covariance": self.covariance.tolist(),
            "filter_noise_rms": self.filter_noise_rms,
            "warnings": list(self.warnings),
            **(
                {}
                if self.eigenvalue_ranges is None
                else {"eigenvalue_ranges": self.eigenvalue_ranges}
            ),
            "safety": self.safety,
            "unreachable_intervals": [list(v) for v in self.unreachable_intervals],
        }

    def to_json(self, indent: int | None = 2) -> str:
        """The report as strict JSON (NaN and infinities as ``null``)."""
        return json.dumps(to_json_data(self.to_dict()), indent=indent, allow_nan=False)

    def to_text(self) -> str:
        """A readable multi-line report; every number names its equation."""
        sampled = self.mode == "sampled"
        tag = "" if sampled else "  (for sampled mode; this scenario runs in exact mode)"
        lo, hi = self.gershgorin_interval
        best = self.max_stable_sample_period
        best_s = "unbounded (up to 100 s)" if best is None else f"{best:.4g} s"
        filt = "on" if self.filter_enabled else "off (numbers for k_c as configured)"
        stable = "stable" if self.sampled_spectral_radius < 1 else "UNSTABLE"
        fstable = "stable" if self.filter_euler_spectral_radius < 1 else "UNSTABLE"
        noise = "n/a" if self.filter_noise_rms is None else f"{self.filter_noise_rms:.4g} m"
        lines = [
            f"Analysis of scenario '{self.scenario}' (mode {self.mode})",
            "graph",
            f"  leaders: {list(self.leaders)}   followers: {list(self.followers)}",
            f"  reachable from the target (Assumption 2): {'yes' if self.reachable else 'NO'}",
            *self._unreachable_lines(),
            *self._spectra_lines(),
            "enclosing law (14)-(15)",
            f"  convergence_rate (exact mode, e' = -K e): {self.convergence_rate:.4g} 1/s",
            f"  sampled_spectral_radius at T_s = {self.sample_period:g} s: "
            f"{self.sampled_spectral_radius:.4f} ({stable}){tag}",
            f"  max_stable_sample_period: {best_s}{tag}",
            f"consensus filter (34)-(35): {filt}, k_c = {self.filter_gain:g} 1/s",
            f"  filter_eigenvalues of I + D + L: {_eig_text(self.filter_eigenvalues)}",
            f"  gershgorin_interval (37): [{lo:g}, {hi:g}]",
            f"  filter_rate k_c Re lambda_min: {self.filter_rate:.4g} 1/s",
            f"  epsilon_bound (38) with nu = {self.target_max_speed:.4g} m/s: "
            f"{self.epsilon_bound:.4g} m",
            f"  filter_euler_spectral_radius rho(I - T_s k_c F) at T_s = {self.sample_period:g} s:"
            f" {self.filter_euler_spectral_radius:.4f} ({fstable}){tag}",
            f"  filter_euler_max_period: {self.filter_euler_max_period:.4g} s{tag}",
            f"  filter_noise_rms (steady state, W = {self.covariance.tolist()} m^2, "
            f"sensor period {self.sensor_period:g} s): {noise}",
        ]
        lines += self._safety_lines()
        if self.warnings:
            lines.append("warnings")
            lines += [f"  - {w}" for w in self.warnings]
        else:
            lines.append("warnings: none")
        return "\n".join(lines)

    def _safety_lines(self) -> list[str]:
        """The safety feasibility of the circle, one number per line."""
        rep = self.safety
        if rep is None:
            return []
        on = "on" if rep["enabled"] else "off (what enabling it would meet)"
        form = rep["form"]
        tight = ", the sampled form's tightened d_2" if form == "sampled" else ""
        verdict = "feasible" if rep["feasible"] else "INFEASIBLE"
        crossings = rep["obstacles"]
        lines = [
            f"safety filter: {on}; formation circle {verdict} ({form} form{tight})",
            f"  neighbour spacing 2 xi sin(pi/N): {rep['neighbour_spacing']:.4g} m, "
            f"distance {rep['distance']:.4g} m",
            f"  target clearance xi - |r_d|: {rep['target_clearance']:.4g} m, "
            f"target distance {rep['target_distance']:.4g} m",
            f"  share speed gamma (s^2 - d^2) / (4 s): {rep['share_speed']:.4g} m/s, "
            f"target max speed {self.target_max_speed:.4g} m/s",
            f"  obstacles crossing the circle: {len(crossings) if crossings else 'none'}",
        ]
        lines += [f"  - {reason}" for reason in rep["reasons"]]
        return lines

    def _unreachable_lines(self) -> list[str]:
        return [
            f"  UNREACHABLE: vehicle {v} from {t0:g} s to {t1:g} s (graph.allow_unrooted)"
            for v, t0, t1 in self.unreachable_intervals
        ]

    def _spectra_lines(self) -> list[str]:
        ranges = self.eigenvalue_ranges
        if ranges is not None:
            return [
                f"  {name}_eigenvalues: real parts in [{lo:.4g}, {hi:.4g}] (extremes only: "
                f"more than {EIGENVALUE_LIST_LIMIT} vehicles)"
                for name, (lo, hi) in ranges.items()
            ]
        return [
            f"  laplacian_eigenvalues L_(N+1) (3): {_eig_text(self.laplacian_eigenvalues)}",
            "  grounded_laplacian_eigenvalues M = L_f + diag(b): "
            f"{_eig_text(self.grounded_laplacian_eigenvalues)}",
        ]

    def __str__(self) -> str:
        return self.to_text()


#: Largest work of the noise series of :func:`filter_noise_rms`, in
#: (sensor period / step) x leaders^3 multiply-adds: about a minute of one core.
NOISE_SERIES_BUDGET = 1e11


def _noise_rms(
    ops: FilterOperators,
    covariance: np.ndarray,
    sensor_period: float,
    step: float,
    method: Literal["exact", "euler"],
    notes: list[str],
) -> float | None:
    """The RMS over leaders of :func:`filter_noise_rms`, or None (with a note) beyond the budget."""
    work = 2.0 * (sensor_period / step) * float(ops.index.size) ** 3
    if work > NOISE_SERIES_BUDGET:
        notes.append(
            f"filter_noise_rms not computed: {sensor_period / step:.3g} steps per sensor period "
            f"with {ops.index.size} leaders exceed the series' budget"
        )
        return None
    rms = filter_noise_rms(ops, covariance, sensor_period, step, method)
    return float(np.sqrt(np.mean(rms**2)))


def analyze(
    scenario: Scenario | Mapping[str, Any] | str | Path, *, setup: RunSetup | None = None
) -> Analysis:
    """Analyse a scenario's graph, gains and filter (no simulation).

    Parameters
    ----------
    scenario : Scenario, mapping, path or preset name
    setup : RunSetup, optional
        What a run of this very scenario object already computed
        (``Result.setup``): its filter operators, its target and the spectral
        radii of its stability check are reused, not computed again. Ignored
        when it belongs to another scenario.

    Returns
    -------
    Analysis

    Notes
    -----
    The sampled-loop and Euler-filter numbers are computed in both modes at
    the scenario's ``sample_period`` and labelled as such in the text form.
    Eigenvalue lists of :math:`\\mathcal{L}_{N+1}` and M are dense and are
    left out (``None``) beyond :data:`EIGENVALUE_LIST_LIMIT` vehicles, which
    get their extremes (``eigenvalue_ranges``) from two sparse solves.
    """
    sc = load_scenario(scenario)
    if setup is not None and setup.plan.scenario is not sc:
        setup = None
    graph = sc.network
    gains = sc.vehicles.gains
    ops = FilterOperators(graph, sc.filter.gain) if setup is None else setup.plan.filt
    known = None if setup is None else setup.stability
    notes: list[str] = []
    if sc.changing:
        notes.append(
            f"a changing team ({len(sc.epochs)} epoch(s)): the spectra and periods below are "
            "those of the union of the run's graphs; each graph was checked for Assumption 2"
        )

    dense = graph.n <= EIGENVALUE_LIST_LIMIT
    lap = _sorted_eigenvalues(graph.laplacian().toarray()) if dense else None
    grounded = _sorted_eigenvalues(graph.grounded_laplacian.toarray()) if dense else None
    ranges: dict[str, list[float]] | None = None
    if not dense:
        low, high = _grounded_range(graph)
        ranges = {"laplacian": [0.0, high], "grounded_laplacian": [low, high]}

    bad = ops.asymmetric_edges()
    if bad:
        s, t = bad[0]
        notes.append(
            f"leader edge [{s}, {t}] has no reverse edge [{t}, {s}]: the filter's Gershgorin "
            "interval (37) and bound (38) assume an undirected leader graph (real parts used)"
        )
    fvals = ops.eigenvalues
    interval = gershgorin_interval(ops)
    nu = (sc.build_target() if setup is None else setup.plan.target).max_speed(sc.duration)
    eps = epsilon_bound(ops, nu)
    if ops.adjacency.nnz == 0 and ops.index.size > 1:
        notes.append("the leaders share no edges: each filter only low-passes its own measurement")

    period = sc.sample_period
    # The run's stability check computed these at T_s for the same graph and gains.
    rho = sampled_spectral_radius(graph, gains, period) if known is None else known.spectral_radius
    best = max_stable_sample_period(graph, gains)
    if known is not None and known.filter_spectral_radius is not None:
        frho = known.filter_spectral_radius
    else:
        frho = ops.euler_spectral_radius(period)
    fbest = ops.euler_max_period()
    if sc.mode == "sampled" and rho >= 1:
        notes.append(
            f"sampled loop unstable at T_s = {period:g} s (spectral radius {rho:.4f}); "
            f"largest stable period {best if best is None else f'{best:.4g} s'}"
        )
    if sc.mode == "sampled" and sc.filter.enabled and frho >= 1:
        notes.append(
            f"Euler filter unstable at T_s = {period:g} s (spectral radius {frho:.4f}); "
            f"largest stable period {fbest:.4g} s"
        )

    cov = sc.covariance
    noisy = bool(np.any(cov != 0))
    if noisy and not sc.filter.enabled:
        notes.append("noisy sensor with the filter off: leaders use their raw held measurements")
    if sc.sensor.period > sc.dt * 1.000001:
        notes.append(
            f"held sensor samples (period {sc.sensor.period:g} s) add a lag of up to "
            f"nu * period = {nu * sc.sensor.period:.3g} m that (38) does not include"
        )
    noise_rms: float | None
    if sc.mode == "exact":
        noise_rms = _noise_rms(ops, cov, sc.sensor.period, sc.dt, "exact", notes)
    else:
        step = period
        sensor = sc.sensor.period
        if sensor >= period:
            effective = sensor
        else:
            # The controller reads the newest sample at each tick: a fresh one every tick.
            effective = period if is_multiple(period, sensor) else math.nan
        if math.isfinite(effective) and is_multiple(effective, step):
            noise_rms = _noise_rms(ops, cov, effective, step, "euler", notes)
        else:
            noise_rms = None
            notes.append("filter_noise_rms not computed: sensor and sample periods incommensurate")
    return Analysis(
        scenario=sc.name,
        mode=sc.mode,
        leaders=graph.leaders,
        followers=graph.followers,
        reachable=not graph.unreachable(),
        laplacian_eigenvalues=lap,
        grounded_laplacian_eigenvalues=grounded,
        filter_enabled=sc.filter.enabled,
        filter_gain=float(sc.filter.gain),
        filter_eigenvalues=fvals,
        gershgorin_interval=interval,
        target_max_speed=float(nu),
        epsilon_bound=float(eps),
        filter_rate=float(ops.gain * np.min(fvals.real)),
        convergence_rate=float(np.min(gains)),
        sample_period=float(period),
        sampled_spectral_radius=float(rho),
        max_stable_sample_period=best,
        filter_euler_spectral_radius=float(frho),
        filter_euler_max_period=float(fbest),
        sensor_period=float(sc.sensor.period),
        covariance=cov,
        filter_noise_rms=noise_rms,
        warnings=tuple(notes),
        eigenvalue_ranges=ranges,
        safety=_safety_report(sc),
        unreachable_intervals=tuple(unreachable_intervals(sc.epochs, sc.duration)),
    )


def _safety_report(sc: Scenario) -> dict[str, Any]:
    """:meth:`Scenario.safety_feasibility` as plain data: crossings as named records."""
    rep = dict(sc.safety_feasibility())
    crossings = rep["obstacles"]
    assert isinstance(crossings, list)
    rep["obstacles"] = [
        {"obstacle": int(o), "path_sample": int(c), "gap_m": float(gap)} for o, c, gap in crossings
    ]
    return rep


# -------------------------------------------------------- transfer function
def filter_transfer_function(
    source: Source | Mapping[str, Any] | Path, kind: Literal["mimo", "common"] = "mimo"
) -> ct.StateSpace:
    r"""The consensus filter's transfer function (36) as a :mod:`control` system.

    Parameters
    ----------
    source : Scenario, mapping, preset name or FilterOperators
        The leader graph and :math:`k_c` (the filter need not be enabled).
    kind : {"mimo", "common"}
        ``"mimo"``: H(s) of (36), 2m inputs (the leaders' measurements
        :math:`\tilde r^1_x, \tilde r^1_y, \tilde r^2_x, \dots`, m) to 2m
        outputs (the filter states in the same order).
        ``"common"``: one input, the x coordinate of a measurement common to
        every leader (:math:`\tilde r = 1\otimes r_{obj}`), to m outputs, each
        leader's x state: :math:`k_c(sI + k_cF)^{-1}G\mathbf{1}`. The two
        coordinates are decoupled and identical, so this is the whole
        tracking response; its DC gain is 1 for every leader because
        :math:`F\mathbf{1} = G\mathbf{1} = \mathbf{1} + d`.

    Returns
    -------
    control.StateSpace
        Poles at :math:`-k_c\lambda(F)`, inside :math:`-k_c` times (37).
    """
    import control as ct

    ops = _operators(source)
    f = ops.F.toarray()
    g = ops.G.toarray()
    m = f.shape[0]
    k = ops.gain
    names = [f"leader {int(i) + 1}" for i in ops.index]
    if kind == "mimo":
        eye2 = np.eye(2)
        return ct.ss(
            -k * np.kron(f, eye2),
            k * np.kron(g, eye2),
            np.eye(2 * m),
            np.zeros((2 * m, 2 * m)),
            inputs=[f"{n} meas {c}" for n in names for c in "xy"],
            outputs=[f"{n} filter {c}" for n in names for c in "xy"],
        )
    if kind == "common":
        return ct.ss(
            -k * f,
            k * g.sum(axis=1, keepdims=True),
            np.eye(m),
            np.zeros((m, 1)),
            inputs=["target x"],
            outputs=[f"{n} filter x" for n in names],
        )
    raise ScenarioError("kind", f"got {kind!r}, expected 'mimo' or 'common'")


@dataclass(frozen=True, eq=False)
class FilterFrequencyResponse:
    """The filter's frequency response per leader.

    Attributes
    ----------
    omega : numpy.ndarray, shape (n,)
        Angular frequencies, rad/s.
    leaders : tuple of int
        1-based numbers of the leaders, the row order below.
    magnitude, phase : numpy.ndarray, shape (m, n)
        Common-mode response (:func:`filter_transfer_function` with
        ``kind="common"``): gain (1 = perfect tracking) and phase (rad) from
        the target's coordinate to each leader's estimate of it.
    noise_gain : numpy.ndarray, shape (m, n)
        :math:`\\sqrt{\\sum_j |H_{ij}(j\\omega)|^2}` per coordinate: the
        amplitude gain from independent, equal-variance noise on every
        leader's measurement to leader i's estimate (1 at every frequency for
        a leader with no leader neighbours, below 1 where averaging helps).
    bandwidth : numpy.ndarray, shape (m,)
        First frequency where the common-mode magnitude falls below
        :math:`1/\\sqrt 2`, rad/s (NaN if it stays above on the grid).
    """

    omega: np.ndarray
    leaders: tuple[int, ...]
    magnitude: np.ndarray
    phase: np.ndarray
    noise_gain: np.ndarray
    bandwidth: np.ndarray


def filter_frequency_response(
    source: Source | Mapping[str, Any] | Path, omega: np.ndarray | None = None
) -> FilterFrequencyResponse:
    """Evaluate the filter's transfer function (36) on a frequency grid, per leader.

    Parameters
    ----------
    source : Scenario, mapping, preset name or FilterOperators
    omega : numpy.ndarray, optional
        rad/s; default 400 log-spaced points from :math:`0.01 k_c\\lambda_{min}`
        to :math:`100 k_c\\lambda_{max}`.

    Returns
    -------
    FilterFrequencyResponse
    """
    import control as ct

    ops = _operators(source)
    lam = ops.gain * np.abs(ops.eigenvalues)
    if omega is None:
        omega = np.logspace(np.log10(0.01 * lam.min()), np.log10(100.0 * lam.max()), 400)
    omega = np.asarray(omega, dtype=float)
    if omega.ndim != 1 or omega.size == 0 or not np.all(np.isfinite(omega)) or omega.min() <= 0:
        raise ScenarioError("omega", "expected a 1-D array of positive finite frequencies")
    common = ct.frequency_response(filter_transfer_function(ops, "common"), omega, squeeze=False)
    mag = np.asarray(common.magnitude)[:, 0, :]
    phase = np.asarray(common.phase)[:, 0, :]
    # One coordinate of the MIMO system: the x inputs to the x outputs.
    k = ops.gain
    f = ops.F.toarray()
    g = ops.G.toarray()
    m = f.shape[0]
    per_coord = ct.ss(-k * f, k * g, np.eye(m), np.zeros((m, m)))
    full = ct.frequency_response(per_coord, omega, squeeze=False)
    noise = np.sqrt(np.sum(np.asarray(full.magnitude) ** 2, axis=1))
    below = mag < 1.0 / math.sqrt(2.0)
    bw = np.where(below.any(axis=1), omega[np.argmax(below, axis=1)], np.nan)
    return FilterFrequencyResponse(
        omega=omega,
        leaders=tuple(int(i) + 1 for i in ops.index),
        magnitude=mag,
        phase=phase,
        noise_gain=noise,
        bandwidth=bw,
    )


# ------------------------------------------------------------ filter alone
@dataclass(frozen=True, eq=False)
class FilterRun:
    """The consensus filter run alone on a scenario's target and sensors.

    Attributes
    ----------
    time : numpy.ndarray, shape (n_t,)
        s.
    leaders : tuple of int
        1-based leader numbers (axis 2 below).
    estimate : numpy.ndarray, shape (trials, n_t, m, 2)
        Filter states :math:`x^c_i`, m.
    truth : numpy.ndarray, shape (n_t, 2)
        True target position, m.
    """

    time: np.ndarray
    leaders: tuple[int, ...]
    estimate: np.ndarray
    truth: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """:math:`x^c_i - r_{obj}`, shape (trials, n_t, m, 2), m."""
        return self.estimate - self.truth[None, :, None, :]

    def rms(self, start: float = 1.0 - FILTER_WINDOW) -> np.ndarray:
        """RMS of the error over leaders and the run from fraction ``start`` on, shape (trials,).

        The default, the start of :data:`encircle.metrics.FILTER_WINDOW`, makes
        this the definition of the ``filter_rmse`` metric.
        """
        t0 = self.time[0] + start * (self.time[-1] - self.time[0])
        keep = self.time >= t0
        err = self.error[:, keep]
        return np.sqrt(np.mean(np.sum(err**2, axis=-1), axis=(1, 2)))


def simulate_filter(
    scenario: Scenario | Mapping[str, Any] | str | Path,
    *,
    trials: int = 1,
    seed: int | None = None,
    first_trial: int = 0,
    target: Target | None = None,
) -> FilterRun:
    r"""Run the consensus filter (35) alone, without vehicles.

    The filter's input is the leaders' held measurements (32) and nothing
    else, so its error can be studied without simulating the team. The noise
    is exactly what :func:`~encircle.simulate` draws for the same scenario,
    seed and trial (the random initial poses are drawn first and discarded).
    The filter runs whether or not ``filter.enabled`` is set.

    In exact mode the measurement is constant over each ``dt`` step and the
    linear filter is propagated exactly, :math:`x^{j+1} = e^{-k_cFh}x^j +
    F^{-1}(I - e^{-k_cFh})G\tilde r^j` (the full simulation's RK4 agrees to
    its truncation error); in sampled mode it is the forward-Euler form at the
    controller ticks, as in the full simulation.

    Parameters
    ----------
    scenario, trials, seed, first_trial, target
        As for :func:`~encircle.simulate`.

    Returns
    -------
    FilterRun
    """
    sc = load_scenario(scenario)
    if not isinstance(trials, int) or trials < 1:
        raise ScenarioError("trials", f"got {trials!r}, expected a whole number >= 1")
    root = sc.seed if seed is None else int(seed)
    if root < 0:
        raise ScenarioError("seed", f"got {root}, expected a non-negative integer")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EncircleWarning)
        plan = make_plan(sc, target)
    ops = plan.filt
    if not sc.filter.enabled:
        ops.warn_if_asymmetric()
    m = ops.index.size
    grid = time_grid(sc)
    dt, n_steps, time = grid.dt, grid.n_steps, grid.time
    meas_all = draw_trials(plan, grid, root, first_trial, trials).measurements
    idx = grid.sample_index

    if sc.mode == "exact":
        phi, gam = _step_maps(ops, dt, "exact")
        every = 1
    else:
        sub = grid.sub
        rho = ops.euler_spectral_radius(sub * dt)
        if rho >= 1.0 and not sc.allow_unstable:
            best = ops.euler_max_period()
            raise UnstableSettingError(
                "sample_period",
                f"got {sc.sample_period} s, which makes the sampled consensus filter unstable "
                f"(spectral radius {rho:.4f} >= 1); expected a period below {best:.4g} s",
                rho,
                best,
            )
        phi, gam = _step_maps(ops, sub * dt, "euler")
        every = sub
    out = np.empty((trials, n_steps + 1, m, 2))
    x = np.array(meas_all[:, 0], dtype=float)
    held = meas_all[:, 0]
    for k in range(n_steps + 1):
        out[:, k] = x
        if k == n_steps:
            break
        if k % every == 0:
            held = meas_all[:, idx[k]]
            x_next = np.einsum("ij,tjc->tic", phi, x) + np.einsum("ij,tjc->tic", gam, held)
        if (k + 1) % every == 0:
            x = x_next
    return FilterRun(time, tuple(int(i) + 1 for i in ops.index), out, plan.target.evaluate(time).r)
