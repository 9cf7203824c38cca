"""Monte Carlo study of the safety filter on Case 1 from random starts (docs/safety.md).

Runs `paper-sim-case1` with record="metrics" for TRIALS trials (seed 11): without
the safety filter, with `[safety] enabled = true` (its defaults, the escape rule
on), with the filter but `escape = false`, and, to separate the measurement noise
from the filter, without and with the filter at `sensor.covariance = 0`. It
prints, per run: how many trials collide (bodies of robot_radius overlap), the
smallest body-centre separation, the redraws of safe starts, infeasible solves and
deadlocks, the wall time, how many trials meet C1, C2, C3 (the tolerances of
encircle.report), and with the filter every trial that misses C1 or C2, with the
reason read from its metrics.

Then the paired comparison of the runs without and with the filter, trial by trial
(C1-C3 all met or not):

* by trial index (the same seed): a trial whose first draw of starts is safe has the
  same starts and the same noise in both runs; a trial whose starts were redrawn
  (with the filter on) has other starts and, since the noise is drawn after the
  poses, other noise;
* on the same draws: the run without the filter is repeated on the starts and noise
  of the run with it (this script hands `simulate` the filter-on run's draws), so
  that the filter is the only difference. Every trial that meets C1-C3 there without
  the filter and misses with it is listed, with its reason (deadlock, infeasible
  solves, or the criterion missed and its value in both runs).

Also draws the figure docs/figures/safety-separation.png (smallest separation over
time of one trial, without and with the filter, the safe distance drawn).

Run: python docs/scripts/safety_study.py [TRIALS]   (default 10000)
"""

from __future__ import annotations

import contextlib
import importlib
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

import encircle
from encircle.plan import make_plan
from encircle.plotting import plot_min_separation
from encircle.report import HEADING_TOL, RADIUS_TOL, SPACING_TOL

SEED = 11
FIGURE = Path(__file__).resolve().parent.parent / "figures" / "safety-separation.png"
#: The module whose draw function the run on the same draws replaces.
_SIMULATE = importlib.import_module("encircle.simulate")


RUNS = (
    ("without safety", {"safety.enabled": False}),
    ("with safety", {"safety.enabled": True}),
    ("with safety, escape = false", {"safety.enabled": True, "safety.escape": False}),
    ("without safety, no noise", {"safety.enabled": False, "sensor.covariance": 0.0}),
    ("with safety, no noise", {"safety.enabled": True, "sensor.covariance": 0.0}),
)


def _scenario(updates: dict[str, object]) -> encircle.Scenario:
    return encircle.load_scenario("paper-sim-case1").replace(**updates)


@contextlib.contextmanager
def _draws_of(on: encircle.Scenario) -> Iterator[None]:
    """Within the block, `simulate` draws every trial's starts and noise as the run of
    ``on`` (the filter on) draws them: safe starts, and the noise drawn after them."""
    draw = _SIMULATE.draw_trials
    plan = make_plan(on)

    def same_draws(_plan: object, grid: object, seed: int, first: int, count: int) -> object:
        return draw(plan, grid, seed, first, count)

    _SIMULATE.draw_trials = same_draws
    try:
        yield
    finally:
        _SIMULATE.draw_trials = draw


def _run(sc: encircle.Scenario, trials: int) -> tuple[encircle.Result, float]:
    t0 = time.perf_counter()
    res = encircle.simulate(sc, trials=trials, seed=SEED, record="metrics")
    return res, time.perf_counter() - t0


def _met(m: dict[str, np.ndarray], sc: encircle.Scenario) -> tuple[np.ndarray, ...]:
    """Per trial: C1, C2, C3 met (the tolerances of encircle.report)."""
    xi = sc.formation.radius
    n = sc.vehicles.count
    ok1 = m["final_max_abs_err_radius"] < RADIUS_TOL * xi
    ok2 = m["final_max_abs_err_spacing"] < SPACING_TOL * 2 * math.pi / n
    ok3 = m["final_max_abs_err_heading"] < HEADING_TOL
    return ok1, ok2, ok3


def _all3(m: dict[str, np.ndarray], sc: encircle.Scenario) -> np.ndarray:
    ok1, ok2, ok3 = _met(m, sc)
    return ok1 & ok2 & ok3


def _reason(t: int, m: dict[str, np.ndarray]) -> str:
    """Why trial t of a run with the filter misses: deadlock, infeasible, or slow."""
    why = []
    if m["safety_deadlocks"][t] > 0:
        why.append(f"deadlock ({m['safety_deadlocks'][t]:.0f} vehicles)")
    if m["safety_infeasible"][t] > 0:
        why.append(f"infeasible solves ({m['safety_infeasible'][t]:.0f})")
    return "; ".join(why)


def _errors(t: int, m: dict[str, np.ndarray]) -> str:
    return (
        f"C1 {m['final_max_abs_err_radius'][t]:.4g} m, "
        f"C2 {m['final_max_abs_err_spacing'][t]:.4g} rad, "
        f"C3 {m['final_max_abs_err_heading'][t]:.4g} rad"
    )


def _misses(m: dict[str, np.ndarray], sc: encircle.Scenario) -> list[str]:
    ok1, ok2, ok3 = _met(m, sc)
    out = []
    for t in np.flatnonzero(~(ok1 & ok2)):
        failed = [c for c, ok in (("C1", ok1), ("C2", ok2), ("C3", ok3)) if not ok[t]]
        why = _reason(t, m) or f"slow: settling time {m['settling_time_radius'][t]:.4g} s"
        out.append(f"trial {t}: misses {', '.join(failed)} ({_errors(t, m)}); {why}")
    return out


def _paired(label: str, off: np.ndarray, on: np.ndarray, subset: np.ndarray) -> None:
    """Counts of the four outcomes (C1-C3 met without / with the filter) over ``subset``."""
    f, n = off[subset], on[subset]
    print(
        f"  {label} ({int(subset.sum())} trials): met in both {int((f & n).sum())}, "
        f"without only {int((f & ~n).sum())}, with only {int((~f & n).sum())}, "
        f"in neither {int((~f & ~n).sum())}"
    )


def _report(label: str, res: encircle.Result, wall: float, on: bool) -> None:
    m = res.trial_metrics
    trials = res.trials
    rho = res.scenario.safety.robot_radius
    print(f"{label}: {trials} trials, {wall:.1f} s")
    print(f"  trials with a collision: {int((m['collisions'] > 0).sum())}")
    print(f"  colliding pairs in all: {int(m['collisions'].sum())}")
    print(f"  smallest separation: {m['min_separation'].min():.4f} m (2 rho = {2 * rho:g} m)")
    print(f"  trials below 2 rho - 2 mm: {int((m['min_separation'] < 2 * rho - 2e-3).sum())}")
    print(f"  smallest body distance to the target: {m['min_target_distance'].min():.4f} m")
    ok1, ok2, ok3 = _met(m, res.scenario)
    print(
        f"  met: C1 {int(ok1.sum())}, C2 {int(ok2.sum())}, C3 {int(ok3.sum())}, "
        f"C1 and C2 {int((ok1 & ok2).sum())}, all three {int((ok1 & ok2 & ok3).sum())}"
    )
    if on:
        print(f"  start redraws: {int(m['start_redraws'].sum())} in all")
        print(f"  infeasible solves: {int(m['safety_infeasible'].sum())}")
        print(f"  trials with a deadlock: {int((m['safety_deadlocks'] > 0).sum())}")
        misses = _misses(m, res.scenario)
        met = trials - len(misses)
        all3 = int((ok1 & ok2 & ok3).sum())
        print(f"  C1 and C2 met: {met} of {trials} ({100 * met / trials:.2f} %)")
        print(f"  C1-C3 met: {all3} of {trials} ({100 * all3 / trials:.2f} %)")
        for line in misses:
            print("   ", line)


def main() -> None:
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 10_000
    encircle.simulate("paper-sim-case1", trials=2, record="metrics")  # compile first
    results: dict[str, encircle.Result] = {}
    for label, updates in RUNS:
        res, wall = _run(_scenario(updates), trials)
        results[label] = res
        _report(label, res, wall, bool(updates["safety.enabled"]))
    # The run without the filter on the draws of the run with it.
    label = "without safety, the draws of the run with safety"
    with _draws_of(_scenario({"safety.enabled": True})):
        res, wall = _run(_scenario({"safety.enabled": False}), trials)
    results[label] = res
    _report(label, res, wall, False)

    print("paired comparison of C1-C3 (met without the filter / with it), trial by trial:")
    on_res = results["with safety"]
    sc = on_res.scenario
    on = _all3(on_res.trial_metrics, sc)
    off = _all3(results["without safety"].trial_metrics, sc)
    same = results[label].trial_metrics
    off_same = _all3(same, sc)
    fresh = on_res.trial_metrics["start_redraws"] == 0
    everyone = np.ones(trials, dtype=bool)
    _paired("by trial index, all trials", off, on, everyone)
    _paired("by trial index, starts not redrawn (the same draws)", off, on, fresh)
    _paired("by trial index, starts redrawn (other starts and noise)", off, on, ~fresh)
    _paired("on the same draws, all trials", off_same, on, everyone)
    for name in ("no noise",):
        off_q = _all3(results[f"without safety, {name}"].trial_metrics, sc)
        on_q = _all3(results[f"with safety, {name}"].trial_metrics, sc)
        _paired(f"{name}, by trial index, all trials", off_q, on_q, everyone)
    m = on_res.trial_metrics
    lost = np.flatnonzero(off_same & ~on)
    print(f"  missed with the filter, met without it on the same draws: {lost.size}")
    for t in lost:
        why = _reason(t, m) or "no deadlock, no infeasible solve"
        settle = (
            f"C1 settles at {m['settling_time_radius'][t]:.4g} s "
            f"({same['settling_time_radius'][t]:.4g} s without)"
        )
        print(f"    trial {t}: with {_errors(t, m)}; without {_errors(t, same)}; {settle}; {why}")
    gained = np.flatnonzero(~off_same & on)
    print(f"  met with the filter, missed without it on the same draws: {gained.size}")
    for t in gained:
        print(f"    trial {t}: with {_errors(t, m)}; without {_errors(t, same)}")

    # The figure: the first trial that collides without the filter, with and without it.
    collided = results["without safety"].trial_metrics["collisions"] > 0
    first = int(np.flatnonzero(collided)[0])
    runs = [
        encircle.simulate(_scenario({"safety.enabled": on}), seed=SEED, first_trial=first)
        for on in (False, True)
    ]
    fig = plot_min_separation(runs, labels=["without safety", "with safety"])
    print(f"figure: trial {first}")
    fig.savefig(FIGURE, dpi=120)
    print(f"figure: {FIGURE.name}")


if __name__ == "__main__":
    main()
