r"""Reproduction of the paper: run its presets, judge C1-C3, draw its figures, write a report.

:func:`reproduce` runs ``paper-sim-case1`` (Fig. 6), ``paper-sim-case2`` (Fig. 7),
``paper-sim-case2-hold`` (Fig. 7 with the ramp-then-hold reading of Table I)
and ``paper-experiment`` (Figs. 8-11), saves each run with its figures,
draws each of the paper's Figs. 4 and 6-11 as its own file from the setting
the paper used (:data:`PAPER_FIGURES`), and writes ``report.md``, a
self-contained ``report.html`` (figures embedded) and the machine-readable
``report.json``.

Each paper figure has a caption (:class:`PaperFigure`): what the paper's
figure shows, what this one shows, and the measured numbers that go with it.
Every number names its run and where it comes from: a metric of that run
(``metrics.json``), a field of its :class:`~encircle.Analysis`, or one of
the functions of :data:`COMPUTED` applied to its result.

Verdicts are computed from the measured metrics of :mod:`encircle.metrics`
against these tolerances (the paper states limits, not tolerances):

* C1 met when ``final_max_abs_err_radius`` :math:`< 0.05\,\xi` (:data:`RADIUS_TOL`);
* C2 met when ``final_max_abs_err_spacing`` :math:`< 0.05 \cdot 2\pi/N` (:data:`SPACING_TOL`);
* C3 met when ``final_max_abs_err_heading`` :math:`< 0.1` rad (:data:`HEADING_TOL`);
* the filter's error is judged met when ``filter_rmse`` is below the RMS error of
  the raw measurements over the same leaders and window (the filter reduces
  the influence of the noise, Section V).

``final_max_abs_*`` is the worst vehicle's mean absolute error over the final
window (the last :data:`~encircle.metrics.FINAL_WINDOW` of the run). With the
speed-adaptive formation (25)-(26) the vehicles gather toward the moving
direction by design, so C2 against the nominal angles is not expected to hold;
the verdict says so.

The analysis part formats the scenario's :class:`~encircle.Analysis`: the
Gershgorin interval (37), the bound (38) next to the filter error of a
noise-free rerun, and the sampled controller's spectral radius and largest
stable period (NOTES section 3).
"""

from __future__ import annotations

import base64
import html
import json
import math
import platform
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .analysis import Analysis, analyze
from .errors import NumericalError, ScenarioError
from .filters import FilterOperators
from .io import save_result
from .metrics import FINAL_WINDOW, SETTLE_FRACTION, filter_window, final_window
from .results import Result
from .scenario import Scenario, is_multiple, load_scenario
from .simulate import simulate
from .version import __version__

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "COMPUTED",
    "HEADING_TOL",
    "PAPER_FIGURES",
    "PRESETS",
    "RADIUS_TOL",
    "SPACING_TOL",
    "FigureNumber",
    "PaperFigure",
    "Verdict",
    "along_track_offset",
    "analysis_rows",
    "compressed_angles",
    "final_bearings",
    "leader_estimate_spread",
    "objective_verdicts",
    "predicted_lag",
    "raw_measurement_rmse",
    "reproduce",
]

#: The presets :func:`reproduce` runs, in report order.
PRESETS = ("paper-sim-case1", "paper-sim-case2", "paper-sim-case2-hold", "paper-experiment")
#: C1 tolerance as a fraction of the enclosing radius xi.
RADIUS_TOL = 0.05
#: C2 tolerance as a fraction of the nominal spacing 2 pi / N.
SPACING_TOL = 0.05
#: C3 tolerance, rad.
HEADING_TOL = 0.1

_CAPTIONS = {
    "trajectories": "Trajectories of the virtual vehicles (x initial, dot final) and the "
    "target, with the final enclosing circle (paper Figs. 6-8).",
    "relative": "r̂ᵢ − r_obj and θᵢ − θ_obj (paper Fig. 9).",
    "measurements": "Leaders' noisy target measurements (paper Fig. 10).",
    "filter": "Consensus-filter outputs (paper Fig. 11).",
    "errors": "C1-C3 error signals.",
}
_FIGURE_OF = {
    "paper-sim-case1": "Fig. 6",
    "paper-sim-case2": "Fig. 7",
    "paper-sim-case2-hold": "Fig. 7, ramp then hold",
    "paper-experiment": "Figs. 8-11",
}


@dataclass(frozen=True)
class Verdict:
    """One row of the objectives table."""

    preset: str
    objective: str
    claim: str
    measured: str
    tolerance: str
    verdict: str
    value: float | None = None
    threshold: float | None = None
    met: bool | None = None


@dataclass
class _Run:
    name: str
    scenario: Scenario
    result: Result
    directory: Path
    theory: Analysis
    figures: list[Path] = field(default_factory=list)
    verdicts: list[Verdict] = field(default_factory=list)
    analysis: list[tuple[str, str]] = field(default_factory=list)
    analysis_text: str | None = None


#: "10 %", "5 %": the metric windows of :mod:`encircle.metrics` as the report writes them.
_FINAL_PERCENT = f"{FINAL_WINDOW * 100:g} %"
_SETTLE_PERCENT = f"{SETTLE_FRACTION * 100:g} %"


# -------------------------------------------------------------------- verdicts
def raw_measurement_rmse(result: Result) -> float | None:
    """Worst trial's RMS over leaders and the filter window of measurement minus truth, m.

    The error of the raw measurements (32) that ``filter_rmse`` is judged
    against; ``None`` for a result with no samples.
    """
    if result.time.size == 0:
        return None
    return float(result.leader_rms_error("meas_x", "meas_y").max())


def _judge(value: float | None, threshold: float) -> bool | None:
    return None if value is None or not math.isfinite(value) else value < threshold


def _word(met: bool | None) -> str:
    return "n/a" if met is None else ("met" if met else "not met")


def objective_verdicts(result: Result, name: str | None = None) -> list[Verdict]:
    """C1, C2, C3 and the filter error of a run, judged against the module tolerances.

    Parameters
    ----------
    result : Result
        With several trials the worst trial counts (:attr:`Result.metrics`).
    name : str, optional
        Label of the run; defaults to the scenario's name.

    Returns
    -------
    list of Verdict
        Four rows: C1, C2, C3, filter.
    """
    sc = result.scenario
    label = name or sc.name
    m = result.metrics
    xi = sc.formation.radius
    n = sc.vehicles.count
    stopped = "" if result.complete else f" (run stopped at t = {result.time[-1]:.4g} s)"
    rows: list[Verdict] = []

    rad = m["final_max_abs_err_radius"]
    settle = m["settling_time_radius"]
    tol = RADIUS_TOL * xi
    met = _judge(rad, tol)
    measured = "—" if rad is None else f"{rad:.4g} m ({100 * rad / xi:.2f} % of ξ)"
    measured += (
        f"; never within {_SETTLE_PERCENT} of ξ"
        if settle is None
        else f"; settled at {settle:.3g} s"
    )
    rows.append(
        Verdict(
            label,
            "C1 radius",
            "‖r_vv,i − r_vobj‖ → ξ",
            measured,
            f"< {RADIUS_TOL:.0%} of ξ = {tol:.4g} m",
            _word(met) + stopped,
            rad,
            tol,
            met,
        )
    )

    sp = m["final_max_abs_err_spacing"]
    tol = SPACING_TOL * 2.0 * math.pi / n
    met = _judge(sp, tol)
    verdict = _word(met)
    if sc.formation.kind == "speed-adaptive" and met is False:
        verdict += (
            " — expected: the speed-adaptive positions (25)-(26) gather the vehicles toward "
            "the moving direction, so the nominal spacing is not kept while the target moves"
        )
    rows.append(
        Verdict(
            label,
            "C2 spacing",
            "φ_{i+1} − φ_i → 2π/N",
            "—" if sp is None else f"{sp:.4g} rad ({math.degrees(sp):.2f}°)",
            f"< {SPACING_TOL:.0%} of 2π/N = {tol:.4g} rad",
            verdict + stopped,
            sp,
            tol,
            met,
        )
    )

    hd = m["final_max_abs_err_heading"]
    met = _judge(hd, HEADING_TOL)
    rows.append(
        Verdict(
            label,
            "C3 heading",
            "θ_i − θ_obj → 0",
            "—" if hd is None else f"{hd:.4g} rad ({math.degrees(hd):.2f}°)",
            f"< {HEADING_TOL:g} rad",
            _word(met) + stopped,
            hd,
            HEADING_TOL,
            met,
        )
    )

    rmse = m.get("filter_rmse")
    raw = raw_measurement_rmse(result)
    if not sc.filter.enabled or rmse is None or raw is None:
        rows.append(Verdict(label, "filter error", "bounded (Theorem 2)", "filter off", "—", "n/a"))
    else:
        met = _judge(rmse, raw)
        rows.append(
            Verdict(
                label,
                "filter error",
                "bounded (Lemma 1, Theorem 2); noise influence reduced (Figs. 10-11)",
                f"RMSE {rmse:.4g} m (raw measurements {raw:.4g} m)",
                f"< raw-measurement RMSE = {raw:.4g} m",
                _word(met) + stopped,
                rmse,
                raw,
                met,
            )
        )
    return rows


# -------------------------------------------------------------------- analysis
def _noise_free_filter_error(scenario: Scenario) -> float | None:
    """Largest stacked filter error :math:`\\|x^c - 1 \\otimes r_{obj}\\|` over the final
    window of a noise-free rerun, m (the quantity (38) bounds)."""
    if not scenario.filter.enabled:
        return None
    try:
        res = simulate(scenario.replace(**{"sensor.covariance": 0.0}))
    except NumericalError as exc:
        res = exc.result
    leaders = np.asarray(scenario.network.leaders) - 1
    ex = res.data["filter_x"][0][:, leaders] - res.data["target_x"][:, None]
    ey = res.data["filter_y"][0][:, leaders] - res.data["target_y"][:, None]
    stacked = np.sqrt(np.sum(ex**2 + ey**2, axis=1))
    return float(stacked[final_window(res.time)].max())


def analysis_rows(
    scenario: Scenario, analysis: Analysis | None = None, *, noise_free: bool = True
) -> list[tuple[str, str]]:
    r"""The analysis of a scenario as (quantity, value) rows.

    Formats :class:`~encircle.Analysis` (computed with :func:`~encircle.analyze`
    when not given). Filter: eigenvalues of :math:`F = I + D + L` on the leader
    graph, the Gershgorin interval (37), :math:`\epsilon` (38) with :math:`\nu`
    the target's largest speed over the run, and (``noise_free``) the measured
    filter error of a noise-free rerun. Controller: spectral radius of the
    sampled loop's tick-to-tick map at ``sample_period`` and the largest stable
    period (NOTES section 3); for an exact-mode scenario these describe a
    digital controller at that period, for reference.
    """
    a = analysis if analysis is not None else analyze(scenario)
    rows: list[tuple[str, str]] = [("leaders", ", ".join(str(i) for i in a.leaders))]
    lam = a.filter_eigenvalues
    lo, hi = a.gershgorin_interval
    inside = bool(np.all((lam.real >= lo - 1e-9) & (lam.real <= hi + 1e-9)))
    rows.append(("eigenvalues of I + D + L", ", ".join(f"{v.real:.4g}" for v in lam)))
    rows.append(
        ("Gershgorin interval (37)", f"[{lo:.4g}, {hi:.4g}] ({'contains' if inside else 'MISSES'})")
    )
    eps = a.epsilon_bound
    rows.append(
        (
            "ε bound (38)",
            f"{eps:.4g} m (ν = {a.target_max_speed:.4g} m/s, k_c = {a.filter_gain:g}, "
            f"m = {len(a.leaders)})",
        )
    )
    if noise_free:
        err = _noise_free_filter_error(scenario)
        if err is None:
            rows.append(("noise-free filter error", "filter off"))
        else:
            note = (
                "; includes the lag of holding each measurement for "
                f"sensor.period = {scenario.sensor.period:g} s"
                + (" and the Euler filter at sample_period" if a.mode == "sampled" else "")
                + ", which (38) does not model"
            )
            rows.append(
                (
                    f"noise-free filter error, last {_FINAL_PERCENT}",
                    f"{err:.4g} m ({err / eps:.2f} ε){note}",
                )
            )
    period = a.sample_period
    rho = a.sampled_spectral_radius
    t_max = a.max_stable_sample_period
    which = "" if a.mode == "sampled" else " (this preset runs the exact controller)"
    rows.append(
        (
            f"sampled controller ρ at T_s = {period:g} s{which}",
            f"{rho:.4g} ({'stable' if rho < 1 else 'UNSTABLE'})",
        )
    )
    if t_max is None:
        rows.append(("largest stable T_s", "every period up to 100 s is stable"))
    else:
        rows.append(
            ("largest stable T_s", f"{t_max:.4g} s (margin {t_max / period:.3g} × {period:g} s)")
        )
    if a.mode == "sampled" and a.filter_enabled:
        rows.append(
            (
                f"sampled filter ρ(I − T_s k_c F) at {period:g} s",
                f"{a.filter_euler_spectral_radius:.4g} "
                f"(stable below {a.filter_euler_max_period:.4g} s)",
            )
        )
    return rows


# ---------------------------------------------------- numbers measured on a run
def final_bearings(result: Result, trial: int = 0) -> np.ndarray:
    r"""Each vehicle's bearing about the virtual target at the end of the run, degrees.

    :math:`\phi_i - \theta_{obj}` at the last sample, with
    :math:`\phi_i = \angle(r_{vv,i} - r_{vobj})` (C2's angle), unwrapped along
    the vehicle numbering so that neighbouring vehicles' bearings differ by
    less than 180 degrees. Compare with :func:`compressed_angles`.

    Returns
    -------
    numpy.ndarray, shape (N,)
    """
    d = result.data
    dx = d["x_vv"][trial][-1] - d["x_vobj"][-1]
    dy = d["y_vv"][trial][-1] - d["y_vobj"][-1]
    rel = np.arctan2(dy, dx) - d["target_theta"][-1]
    wrapped = np.angle(np.exp(1j * rel))
    return np.degrees(np.unwrap(wrapped))


def compressed_angles(result: Result) -> np.ndarray:
    r""":math:`a_i e^{-k_r v}` with :math:`v` the target's speed at the end of the run, degrees.

    The bearings the speed-adaptive positions (25) assign at steady state
    (:math:`\psi_i = \theta_{obj}`, every speed statistic equal to the
    target's speed).

    Returns
    -------
    numpy.ndarray, shape (N,)
    """
    sc = result.scenario
    speed = float(np.linalg.norm(sc.build_target().evaluate(result.time[-1:]).v[0]))
    return np.degrees(sc.angles * math.exp(-sc.formation.k_r * speed))


def along_track_offset(result: Result, trial: int = 0) -> np.ndarray:
    r"""Final-window mean of :math:`(\hat r_i - r_{vobj}) \cdot e_{obj}` per vehicle, m.

    :math:`\hat r_i = r_{vv,i} - R_i` tends to the virtual target when C1-C2
    hold; this is how far it trails (negative) or leads it along the
    target's direction of motion :math:`e_{obj} = [\cos\theta_{obj},
    \sin\theta_{obj}]`. In the paper's Fig. 9, with the target moving along
    +x, it is the gap between the x-curves and the line
    :math:`\alpha = r_{d,x}`.

    Returns
    -------
    numpy.ndarray, shape (N,)
    """
    d = result.data
    rx = d["x_vv"][trial] - d["R_x"][trial] - d["x_vobj"][:, None]
    ry = d["y_vv"][trial] - d["R_y"][trial] - d["y_vobj"][:, None]
    th = d["target_theta"][:, None]
    along = rx * np.cos(th) + ry * np.sin(th)
    return np.asarray(along[final_window(result.time)].mean(axis=0))


def predicted_lag(result: Result) -> np.ndarray:
    r"""Steady-state along-track offset of each vehicle for a target at constant speed, m.

    A noise-free filter (35) driven by :math:`r_{obj} = r_0 + v t` settles
    behind the target by :math:`(k_c F)^{-1} \mathbf 1\, v` along the motion
    (:math:`F = I + \mathcal D_m + \mathcal L_m`); its stacked norm is at most
    :math:`\nu\sqrt m / (k_c \lambda_{min}(F))`, the :math:`\epsilon` of (38).
    The laws (14)-(15) with the true velocity then hold the vehicles at
    :math:`M^{-1} B \delta`, with :math:`\delta` the leaders' lags, :math:`M`
    the grounded Laplacian and :math:`B` placing the leaders among the
    vehicles. Zero without the filter; :math:`v` is the target's speed at the
    end of the run.

    Returns
    -------
    numpy.ndarray, shape (N,)
        Negative: behind the virtual target.
    """
    sc = result.scenario
    n = sc.vehicles.count
    if not sc.filter.enabled:
        return np.zeros(n)
    speed = float(np.linalg.norm(sc.build_target().evaluate(result.time[-1:]).v[0]))
    ops = FilterOperators(sc.network, sc.filter.gain)
    lag = np.linalg.solve(sc.filter.gain * ops.F.toarray(), np.full(ops.index.size, speed))
    delta = np.zeros(n)
    delta[ops.index] = -lag
    return np.asarray(np.linalg.solve(sc.network.grounded_laplacian.toarray(), delta))


def leader_estimate_spread(result: Result, trial: int = 0) -> float:
    """Largest distance between two leaders' filter states over the filter window, m.

    The filter window is the second half of the run
    (:func:`encircle.metrics.filter_window`); 0 with one leader, NaN with
    the filter off.
    """
    if not result.scenario.filter.enabled:
        return math.nan
    leaders = np.asarray(result.scenario.network.leaders) - 1
    half = filter_window(result.time)
    x = result.data["filter_x"][trial][half][:, leaders]
    y = result.data["filter_y"][trial][half][:, leaders]
    gaps = np.hypot(x[:, :, None] - x[:, None, :], y[:, :, None] - y[:, None, :])
    return float(gaps.max())


#: The functions behind the captions' "computed" numbers, by name; each takes a Result.
COMPUTED: dict[str, Callable[[Result], Any]] = {
    "final_bearings": final_bearings,
    "compressed_angles": compressed_angles,
    "along_track_offset": along_track_offset,
    "predicted_lag": predicted_lag,
    "leader_estimate_spread": leader_estimate_spread,
    "raw_measurement_rmse": raw_measurement_rmse,
}


# ------------------------------------------------------------ the paper's figures
#: File of each of the paper's figures that :func:`reproduce` draws, in the paper's order.
PAPER_FIGURES = {
    "Fig. 4": "fig04-graphs.png",
    "Fig. 6": "fig06-case1-trajectories.png",
    "Fig. 7": "fig07-case2-trajectories.png",
    "Fig. 8": "fig08-experiment-trajectories.png",
    "Fig. 9": "fig09-experiment-relative.png",
    "Fig. 10": "fig10-experiment-measurements.png",
    "Fig. 11": "fig11-experiment-filter.png",
}


@dataclass(frozen=True)
class FigureNumber:
    """One measured number of a paper figure's caption.

    Attributes
    ----------
    label : str
        What the number is.
    run : str
        The preset of the run it was measured on.
    source : {"metrics", "analysis", "computed"}
        A metric of the run (``metrics.json`` ``metrics``), a field of its
        analysis (``metrics.json`` ``analysis``), or a function of
        :data:`COMPUTED` applied to its result.
    key : str
        The metric, the analysis field or the function.
    value : float or None
    unit : str
    index : int or None
        The element (0-based vehicle) of a per-vehicle value.
    """

    label: str
    run: str
    source: str
    key: str
    value: float | None
    unit: str
    index: int | None = None

    def text(self) -> str:
        """The value with its unit as the report writes it."""
        if self.value is None or not math.isfinite(self.value):
            return "—"
        if self.unit in ("", "1"):
            return f"{self.value:.4g}"
        # Degrees sit on the number; other units follow a space.
        return f"{self.value:.4g}{'' if self.unit == '°' else ' '}{self.unit}"

    def where(self) -> str:
        """Where the number comes from, for the report."""
        what = {"metrics": "metric", "analysis": "analysis", "computed": "report"}[self.source]
        element = "" if self.index is None else f"[{self.index}]"
        return f"`{self.run}`, {what} `{self.key}{element}`"


@dataclass(frozen=True)
class PaperFigure:
    """One of the paper's figures as :func:`reproduce` draws it.

    Attributes
    ----------
    figure : str
        "Fig. 4", "Fig. 6", ...
    file : str
        File name in the output directory (:data:`PAPER_FIGURES`).
    runs : tuple of str
        The presets it is drawn from.
    paper : str
        What the paper's figure shows.
    shows : str
        What this one shows.
    numbers : tuple of FigureNumber
    """

    figure: str
    file: str
    runs: tuple[str, ...]
    paper: str
    shows: str
    numbers: tuple[FigureNumber, ...]


def _metric(run: _Run, key: str, label: str, unit: str) -> FigureNumber:
    return FigureNumber(label, run.name, "metrics", key, run.result.metrics.get(key), unit)


def _analysis(run: _Run, key: str, label: str, unit: str) -> FigureNumber:
    value = run.theory.to_dict()[key]
    return FigureNumber(label, run.name, "analysis", key, float(value), unit)


def _computed(run: _Run, key: str, label: str, unit: str) -> list[FigureNumber]:
    """One number, or one per vehicle for a per-vehicle function."""
    value = COMPUTED[key](run.result)
    if value is None or np.ndim(value) == 0:
        return [FigureNumber(label, run.name, "computed", key, _float(value), unit)]
    return [
        FigureNumber(f"{label}, vehicle {i + 1}", run.name, "computed", key, float(v), unit, i)
        for i, v in enumerate(np.asarray(value))
    ]


def _float(value: Any) -> float | None:
    return None if value is None else float(value)


def _objectives(run: _Run, prefix: str = "") -> list[FigureNumber]:
    """C1 (with its settling time), C2 and C3 of a run, from its metrics."""
    return [
        _metric(run, "final_max_abs_err_radius", f"{prefix}C1 radius error", "m"),
        _metric(run, "settling_time_radius", f"{prefix}C1 settling time", "s"),
        _metric(run, "final_max_abs_err_spacing", f"{prefix}C2 spacing error", "rad"),
        _metric(run, "final_max_abs_err_heading", f"{prefix}C3 heading error", "rad"),
    ]


def _run_words(run: _Run) -> str:
    sc = run.scenario
    return f"`{run.name}` ({sc.duration:g} s, seed {run.result.seed})"


def _caption_fields(runs: dict[str, _Run]) -> dict[str, str]:
    """The run-dependent words of the captions: each run by name, and the experiment's noise."""
    fields = {name.replace("-", "_"): _run_words(run) for name, run in runs.items()}
    for name, run in runs.items():
        fields[f"{name.replace('-', '_')}_leaders"] = ", ".join(
            str(i) for i in run.scenario.network.leaders
        )
    experiment = runs.get("paper-experiment")
    if experiment is not None:
        sc = experiment.scenario
        fields["W"] = str(sc.sensor.covariance)
        fields["sensor_period"] = f"{sc.sensor.period:g}"
        fields["expected_rms"] = f"{math.sqrt(float(np.trace(sc.covariance))):.3g}"
    return fields


#: What each reproduced figure shows, formatted with :func:`_caption_fields`.
_SHOWS = {
    "Fig. 4": "The graphs the presets use, drawn from their `[graph]` tables: (a) of "
    "{paper_sim_case1}, leaders {paper_sim_case1_leaders} on an undirected ring; (b) of "
    "{paper_experiment}, leaders {paper_experiment_leaders} on an undirected path. The paper "
    "gives the graphs as drawings only; these are the readings of docs/paper-notes.md (The "
    "graphs). Numbers: the filter's slowest rate k_c λ_min(I + D + L) and the bound ε (38) "
    "on each leader graph.",
    "Fig. 6": "The virtual vehicles of {paper_sim_case1}: fixed circle (16), target at "
    "0.06 m/s along +x, consensus filter on leaders {paper_sim_case1_leaders} with "
    "W = 0.01 I; x initial, dot final position, dotted the final circle of radius ξ about "
    "the virtual target.",
    "Fig. 7": "The virtual vehicles of {paper_sim_case2}: positions (25)-(26) with the "
    "reference rules, target speed 0.0012 t. The bearings about the virtual target at the "
    "end of the run are set against a_i exp(−k_r v), the steady-state bearings of (25) at "
    'the final speed v. The ramp-then-hold reading of Table I\'s "0 → 0.06" '
    "(`paper-sim-case2-hold`: 0.06 m/s from t = 50 s on, 80 s) is drawn in "
    "paper-sim-case2-hold/figures/trajectories.png; its numbers are the last rows. C2 is "
    "not meant to hold: (25) gathers the vehicles toward the moving direction.",
    "Fig. 8": "The virtual vehicles of {paper_experiment}: three robots, controller sampled "
    "at 0.2 s (each vehicle uses its neighbours' inputs of the previous tick), target at "
    "0.04 m/s along +x, consensus filter k_c = 1 on all three with W = 0.0024 I.",
    "Fig. 9": "r̂_i − r_obj and θ_i − θ_obj of {paper_experiment}; dashed, the limit "
    "r_vobj − r_obj = Rot(θ_obj) r_d, 0.1 m on x. The x-curves settle a little short of it: "
    "the consensus filter's lag behind the moving target. The along-track offset "
    "(final-window mean, negative = behind) is set against the lag predicted for a target "
    "at constant speed, M⁻¹B (k_c F)⁻¹ 1 v, whose filter part is bounded by ε (38).",
    "Fig. 10": "The three leaders' measurements r̃_obj = r_obj + w_i of {paper_experiment}, "
    "a new draw of w_i ~ N(0, W), W = sensor.covariance = {W}, every sensor period "
    "({sensor_period} s), held in between; dashed the true target. Their RMS error is "
    "√(tr W) = {expected_rms} m in expectation.",
    "Fig. 11": "The three leaders' consensus-filter states x^c_i (34) of {paper_experiment}, "
    "k_c = 1 on the path 1-2-3. Not the Case 1 filter plot: in Case 1 both leaders see each "
    "other and so receive the same measurements (J_1 = J_2 = {{1, 2}}); their difference "
    "decays at 4 k_c = 20 1/s from the first sample and the two curves coincide (the last "
    "row).",
}


def _draw(figure: str, runs: dict[str, _Run]) -> Figure:
    """The paper's figure ``figure`` drawn from its runs."""
    from . import plotting

    if figure == "Fig. 4":
        return plotting.graph_figure(
            [
                ("(a) simulation, Table I", runs["paper-sim-case1"].scenario.network),
                ("(b) experiment, Table II", runs["paper-experiment"].scenario.network),
            ]
        )
    preset, draw = {
        "Fig. 6": ("paper-sim-case1", plotting.trajectory_figure),
        "Fig. 7": ("paper-sim-case2", plotting.trajectory_figure),
        "Fig. 8": ("paper-experiment", plotting.trajectory_figure),
        "Fig. 9": ("paper-experiment", plotting.relative_figure),
        "Fig. 10": ("paper-experiment", plotting.measurement_figure),
        "Fig. 11": ("paper-experiment", plotting.filter_figure),
    }[figure]
    return draw(runs[preset].result)


def _numbers(figure: str, runs: dict[str, _Run]) -> list[FigureNumber]:
    """The measured numbers of the caption of ``figure``."""
    get = runs.get
    if figure == "Fig. 4":
        sim, exp = runs["paper-sim-case1"], runs["paper-experiment"]
        return [
            _analysis(sim, "filter_rate", "(a) slowest filter rate", "1/s"),
            _analysis(sim, "epsilon_bound", "(a) ε (38)", "m"),
            _analysis(exp, "filter_rate", "(b) slowest filter rate", "1/s"),
            _analysis(exp, "epsilon_bound", "(b) ε (38)", "m"),
        ]
    if figure in ("Fig. 6", "Fig. 8"):
        return _objectives(runs["paper-sim-case1" if figure == "Fig. 6" else "paper-experiment"])
    if figure == "Fig. 7":
        run, hold = runs["paper-sim-case2"], get("paper-sim-case2-hold")
        numbers = _objectives(run)
        numbers += _computed(run, "final_bearings", "final bearing", "°")
        numbers += _computed(run, "compressed_angles", "a_i exp(−k_r v)", "°")
        if hold is not None:
            numbers += _objectives(hold, "ramp then hold: ")
            numbers += _computed(hold, "final_bearings", "ramp then hold: final bearing", "°")
        return numbers
    exp = runs["paper-experiment"]
    raw = _computed(exp, "raw_measurement_rmse", "RMS error of the measurements", "m")
    if figure == "Fig. 9":
        return [
            *_computed(exp, "along_track_offset", "along-track offset", "m"),
            *_computed(exp, "predicted_lag", "predicted lag", "m"),
            _analysis(exp, "epsilon_bound", "ε (38)", "m"),
            _metric(exp, "final_max_abs_err_heading", "C3 heading error", "rad"),
        ]
    if figure == "Fig. 10":
        return raw
    numbers = [_metric(exp, "filter_rmse", "RMS filter error", "m"), *raw]
    gap = "largest gap between leaders"
    numbers += _computed(exp, "leader_estimate_spread", gap, "m")
    case1 = get("paper-sim-case1")
    if case1 is not None:
        numbers += _computed(case1, "leader_estimate_spread", gap, "m")
    return numbers


_PAPER_TEXT = {
    "Fig. 4": "Information exchange topologies: (a) the simulation's six vehicles and the "
    "target, (b) the experiment's three vehicles and the target.",
    "Fig. 6": "Simulation results using (16): trajectories of the six vehicles and the "
    "target (× initial, • final virtual vehicle).",
    "Fig. 7": "Simulation using (25): trajectories of the six vehicles and the target, "
    "v_obj = 0.0012 t, t ∈ [0, 50].",
    "Fig. 8": "Experimental results: trajectories of the three vehicles and the target.",
    "Fig. 9": "Experimental results: time plots of r̂_i − r_obj and θ_i − θ_obj.",
    "Fig. 10": "Signal (x_obj, y_obj) with noise w_i: the target positions each vehicle "
    "obtains (W = 0.0024 I).",
    "Fig. 11": "Output (x_c) of the consensus filter of each vehicle in the experiment "
    "(3 leaders, k_c = 1, W = 0.0024 I).",
}

#: The presets each figure is drawn from.
_NEEDS = {
    "Fig. 4": ("paper-sim-case1", "paper-experiment"),
    "Fig. 6": ("paper-sim-case1",),
    "Fig. 7": ("paper-sim-case2",),
    "Fig. 8": ("paper-experiment",),
    "Fig. 9": ("paper-experiment",),
    "Fig. 10": ("paper-experiment",),
    "Fig. 11": ("paper-experiment",),
}


def _paper_figures(runs: list[_Run], root: Path) -> list[PaperFigure]:
    """Draw every paper figure whose runs were made; write it into ``root``."""
    from .plotting import save_figure

    by_name = {Path(r.name).stem: r for r in runs}
    fields = _caption_fields(by_name)
    figures: list[PaperFigure] = []
    for figure, file in PAPER_FIGURES.items():
        needs = _NEEDS[figure]
        if not all(name in by_name for name in needs):
            continue
        save_figure(_draw(figure, by_name), root / file)
        numbers = _numbers(figure, by_name)
        used = tuple(dict.fromkeys([*needs, *(n.run for n in numbers)]))
        shows = _SHOWS[figure].format(**fields)
        figures.append(PaperFigure(figure, file, used, _PAPER_TEXT[figure], shows, tuple(numbers)))
    return figures


# ----------------------------------------------------------------- the runs
def _prepare(name: str, dt: float | None, duration: float | None) -> Scenario:
    sc = load_scenario(name)
    updates: dict[str, Any] = {}
    if duration is not None:
        updates["duration"] = float(duration)
    if dt is not None:
        dt = float(dt)
        periods = [("sensor.period", sc.sensor.period)]
        if sc.mode == "sampled":
            periods.append(("sample_period", sc.sample_period))
        for key, period in periods:
            if not dt > 0 or not is_multiple(period, dt):
                raise ScenarioError(
                    "dt", f"got {dt} s, expected a divisor of {key} = {period} s of {name}"
                )
        updates["dt"] = dt
    return sc.replace(**updates) if updates else sc


# ------------------------------------------------------------------- reporting
def reproduce(
    out: Path | str,
    *,
    dt: float | None = None,
    duration: float | None = None,
    progress: Callable[[str], None] | None = None,
    presets: Sequence[str] = PRESETS,
    analysis: bool = True,
) -> Path:
    """Reproduce the paper's results and figures and write a report.

    Parameters
    ----------
    out : pathlib.Path
        Output directory (created). Each preset goes to ``out/<preset>/``
        (``figures/*.png`` and the saved result); each of the paper's figures
        whose runs are among ``presets`` goes to ``out/<file>`` with the file
        name of :data:`PAPER_FIGURES`; the report is ``out/report.md``,
        ``out/report.html`` (self-contained) and ``out/report.json`` (with
        every caption and its numbers under ``"figures"``).
    dt : float, optional
        Overrides every preset's step, s (coarser for a fast check); it must
        divide ``sensor.period`` and, in sampled mode, ``sample_period``.
    duration : float, optional
        Overrides every preset's duration, s.
    progress : callable, optional
        Called with a short message before each stage.
    presets : sequence of str
        The runs, by preset name or scenario file.
    analysis : bool
        Include the analysis section (one noise-free rerun per preset).

    Returns
    -------
    pathlib.Path
        The Markdown report.

    Raises
    ------
    ScenarioError
        A ``dt`` or ``duration`` the presets cannot take.
    """
    from .plotting import plot_result

    say = progress or (lambda _msg: None)
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    scenarios = [(name, _prepare(name, dt, duration)) for name in presets]
    runs: list[_Run] = []
    for name, sc in scenarios:
        say(f"{name}: simulating {sc.duration:g} s at dt = {sc.dt:g} s")
        try:
            result = simulate(sc)
        except NumericalError as exc:
            result = exc.result
        directory = root / Path(name).stem
        # One analysis per preset: metrics.json, the captions and the analysis section share it.
        theory = analyze(sc)
        run = _Run(name, sc, result, directory, theory)
        say(f"{name}: saving and drawing figures")
        save_result(result, directory, analysis=theory, overwrite=True)
        run.figures = plot_result(result, directory / "figures")
        run.verdicts = objective_verdicts(result, name)
        if analysis:
            say(f"{name}: analysis")
            run.analysis = analysis_rows(sc, theory)
            run.analysis_text = theory.to_text()
        runs.append(run)
    say("drawing the paper's figures")
    figures = _paper_figures(runs, root)
    say("writing the report")
    md = root / "report.md"
    md.write_text(_markdown(runs, figures, root), encoding="utf-8")
    (root / "report.html").write_text(_html(runs, figures, root), encoding="utf-8")
    payload = {
        "tolerances": {
            "radius_fraction_of_xi": RADIUS_TOL,
            "spacing_fraction_of_2pi_over_N": SPACING_TOL,
            "heading_rad": HEADING_TOL,
        },
        "runs": [
            {
                "preset": r.name,
                "dt": r.scenario.dt,
                "duration": r.scenario.duration,
                "complete": r.result.complete,
                "metrics": r.result.metrics,
                "verdicts": [asdict(v) for v in r.verdicts],
                "analysis": dict(r.analysis),
            }
            for r in runs
        ],
        "figures": [asdict(f) for f in figures],
    }
    (root / "report.json").write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
    return md


def _settings(run: _Run) -> str:
    sc = run.scenario
    mode = sc.mode if sc.mode == "exact" else f"sampled at {sc.sample_period:g} s"
    return (
        f"{sc.vehicles.count} vehicles, {sc.formation.kind} formation, ξ = "
        f"{sc.formation.radius:g} m, {mode}, dt = {sc.dt:g} s, duration {sc.duration:g} s, "
        f"seed {run.result.seed}" + ("" if run.result.complete else f"; {run.result.message}")
    )


_INTRO = (
    "Each preset is simulated once; metrics are the worst vehicle's mean absolute error "
    f"over the last {_FINAL_PERCENT} of the run. Verdicts are computed from the measured "
    "values against the stated tolerances: C1 < {r:.0%} of ξ, C2 < {s:.0%} of 2π/N, "
    "C3 < {h:g} rad, filter RMSE (leaders, second half) below the raw measurements' RMSE."
)


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def _figure_markdown(fig: PaperFigure) -> list[str]:
    lines = [
        f"### {fig.figure}: `{fig.file}`",
        "",
        f"![{fig.figure}]({fig.file})",
        "",
        f"**The paper's {fig.figure}.** {fig.paper}",
        "",
        f"**This figure.** {fig.shows}",
        "",
        "| quantity | value | measured on |",
        "|---|---|---|",
    ]
    lines += [
        f"| {_md_cell(n.label)} | {_md_cell(n.text())} | {_md_cell(n.where())} |"
        for n in fig.numbers
    ]
    return [*lines, ""]


def _markdown(runs: list[_Run], figures: list[PaperFigure], root: Path) -> str:
    lines = [
        "# encircle: reproduction of the paper",
        "",
        f"encircle {__version__}, Python {platform.python_version()}.",
        "",
        _INTRO.format(r=RADIUS_TOL, s=SPACING_TOL, h=HEADING_TOL),
        "",
        "## Control objectives",
        "",
        "| preset | objective | paper's claim | measured | tolerance | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for run in runs:
        for v in run.verdicts:
            cells = (v.preset, v.objective, v.claim, v.measured, v.tolerance, v.verdict)
            lines.append("| " + " | ".join(_md_cell(c) for c in cells) + " |")
    if figures:
        lines += ["", "## The paper's figures", ""]
        lines += [f"- [{f.figure}]({f.file})" for f in figures]
        lines.append("")
        for fig in figures:
            lines += _figure_markdown(fig)
    for run in runs:
        lines += ["", f"## {run.name} ({_FIGURE_OF.get(run.name, 'run')})", "", _settings(run), ""]
        if run.analysis:
            lines += ["| analysis | value |", "|---|---|"]
            lines += [f"| {_md_cell(k)} | {_md_cell(v)} |" for k, v in run.analysis]
            lines.append("")
        if run.analysis_text:
            lines += ["```", run.analysis_text.rstrip(), "```", ""]
        for path in run.figures:
            rel = path.relative_to(root).as_posix()
            lines += [f"![{_CAPTIONS.get(path.stem, path.stem)}]({rel})", ""]
    return "\n".join(lines).rstrip() + "\n"


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 70rem; margin: 2rem auto;
       padding: 0 1rem; color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 1rem 0; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.3rem 0.6rem; text-align: left;
         vertical-align: top; }
th { background: #f2f2f2; }
td.met { background: #e6f4e6; } td.notmet { background: #fbe9e7; }
td.na { background: #f4f4f4; }
figure { margin: 1rem 0; } figure img { max-width: 100%; }
figcaption { font-size: 0.85rem; color: #555; }
pre { background: #f6f6f6; padding: 0.6rem; overflow-x: auto; }
"""


def _verdict_class(v: Verdict) -> str:
    return "na" if v.met is None else ("met" if v.met else "notmet")


def _embedded(path: Path, caption: str) -> str:
    """An inline ``<figure>``: the PNG as a data URI, so the page stands alone."""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    alt = html.escape(caption)
    return (
        f'<figure><img alt="{alt}" src="data:image/png;base64,{data}">'
        f"<figcaption>{alt}</figcaption></figure>"
    )


def _figure_html(fig: PaperFigure, root: Path) -> list[str]:
    e = html.escape
    rows = "".join(
        f"<tr><td>{e(n.label)}</td><td>{e(n.text())}</td><td>{e(n.where())}</td></tr>"
        for n in fig.numbers
    )
    return [
        f'<h3 id="{e(fig.file)}">{e(fig.figure)}: {e(fig.file)}</h3>',
        _embedded(root / fig.file, fig.figure),
        f"<p><b>The paper's {e(fig.figure)}.</b> {e(fig.paper)}</p>",
        f"<p><b>This figure.</b> {e(fig.shows)}</p>",
        f"<table><tr><th>quantity</th><th>value</th><th>measured on</th></tr>{rows}</table>",
    ]


def _html(runs: list[_Run], figures: list[PaperFigure], root: Path) -> str:
    e = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>encircle: reproduction of the paper</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>encircle: reproduction of the paper</h1>",
        f"<p>encircle {e(__version__)}, Python {e(platform.python_version())}.</p>",
        f"<p>{e(_INTRO.format(r=RADIUS_TOL, s=SPACING_TOL, h=HEADING_TOL))}</p>",
        "<h2>Control objectives</h2>",
        "<table><tr><th>preset</th><th>objective</th><th>paper's claim</th>"
        "<th>measured</th><th>tolerance</th><th>verdict</th></tr>",
    ]
    for run in runs:
        for v in run.verdicts:
            cells = "".join(
                f"<td>{e(c)}</td>"
                for c in (v.preset, v.objective, v.claim, v.measured, v.tolerance)
            )
            parts.append(f'<tr>{cells}<td class="{_verdict_class(v)}">{e(v.verdict)}</td></tr>')
    parts.append("</table>")
    if figures:
        parts.append("<h2>The paper's figures</h2><ul>")
        parts += [f'<li><a href="#{e(f.file)}">{e(f.figure)}</a></li>' for f in figures]
        parts.append("</ul>")
        for fig in figures:
            parts += _figure_html(fig, root)
    for run in runs:
        parts.append(f"<h2>{e(run.name)} ({e(_FIGURE_OF.get(run.name, 'run'))})</h2>")
        parts.append(f"<p>{e(_settings(run))}</p>")
        if run.analysis:
            parts.append("<table><tr><th>analysis</th><th>value</th></tr>")
            parts += [f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>" for k, v in run.analysis]
            parts.append("</table>")
        if run.analysis_text:
            parts.append(f"<pre>{e(run.analysis_text)}</pre>")
        parts += [_embedded(path, _CAPTIONS.get(path.stem, path.stem)) for path in run.figures]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
