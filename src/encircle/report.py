r"""Reproduction of the paper: run the three presets, judge C1-C3, write a report.

:func:`reproduce` runs ``paper-sim-case1`` (Fig. 6), ``paper-sim-case2``
(Fig. 7) and ``paper-experiment`` (Figs. 8-11), saves each run with its
figures, and writes ``report.md``, a self-contained ``report.html`` (figures
embedded) and the machine-readable ``report.json``.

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
from typing import Any

import numpy as np

from .analysis import Analysis, analyze
from .errors import NumericalError, ScenarioError
from .io import save_result
from .metrics import FINAL_WINDOW, SETTLE_FRACTION, final_window
from .results import Result
from .scenario import Scenario, is_multiple, load_scenario
from .simulate import simulate
from .version import __version__

__all__ = [
    "HEADING_TOL",
    "PRESETS",
    "RADIUS_TOL",
    "SPACING_TOL",
    "Verdict",
    "analysis_rows",
    "objective_verdicts",
    "reproduce",
]

#: The presets :func:`reproduce` runs, in report order.
PRESETS = ("paper-sim-case1", "paper-sim-case2", "paper-experiment")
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
    figures: list[Path] = field(default_factory=list)
    verdicts: list[Verdict] = field(default_factory=list)
    analysis: list[tuple[str, str]] = field(default_factory=list)
    analysis_text: str | None = None


#: "10 %", "5 %": the metric windows of :mod:`encircle.metrics` as the report writes them.
_FINAL_PERCENT = f"{FINAL_WINDOW * 100:g} %"
_SETTLE_PERCENT = f"{SETTLE_FRACTION * 100:g} %"


# -------------------------------------------------------------------- verdicts
def _raw_measurement_rmse(result: Result) -> float | None:
    """Worst trial's RMS over leaders and the filter window of measurement minus truth, m."""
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
    raw = _raw_measurement_rmse(result)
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
    """Reproduce the paper's results and write a report.

    Parameters
    ----------
    out : pathlib.Path
        Output directory (created). Each preset goes to ``out/<preset>/``
        (``figures/*.png`` and the saved result); the report is
        ``out/report.md``, ``out/report.html`` (self-contained) and
        ``out/report.json``.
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
        run = _Run(name, sc, result, directory)
        # One analysis per preset: metrics.json and the analysis section share it.
        theory = analyze(sc)
        say(f"{name}: saving and drawing figures")
        save_result(result, directory, analysis=theory)
        run.figures = plot_result(result, directory / "figures")
        run.verdicts = objective_verdicts(result, name)
        if analysis:
            say(f"{name}: analysis")
            run.analysis = analysis_rows(sc, theory)
            run.analysis_text = theory.to_text()
        runs.append(run)
    say("writing the report")
    md = root / "report.md"
    md.write_text(_markdown(runs, root), encoding="utf-8")
    (root / "report.html").write_text(_html(runs), encoding="utf-8")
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


def _markdown(runs: list[_Run], root: Path) -> str:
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


def _html(runs: list[_Run]) -> str:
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
    for run in runs:
        parts.append(f"<h2>{e(run.name)} ({e(_FIGURE_OF.get(run.name, 'run'))})</h2>")
        parts.append(f"<p>{e(_settings(run))}</p>")
        if run.analysis:
            parts.append("<table><tr><th>analysis</th><th>value</th></tr>")
            parts += [f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>" for k, v in run.analysis]
            parts.append("</table>")
        if run.analysis_text:
            parts.append(f"<pre>{e(run.analysis_text)}</pre>")
        for path in run.figures:
            data = base64.b64encode(path.read_bytes()).decode("ascii")
            caption = e(_CAPTIONS.get(path.stem, path.stem))
            parts.append(
                f'<figure><img alt="{caption}" src="data:image/png;base64,{data}">'
                f"<figcaption>{caption}</figcaption></figure>"
            )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
