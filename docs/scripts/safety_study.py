"""Monte Carlo study of the safety filter on Case 1 from random starts (docs/safety.md).

Runs `paper-sim-case1` with record="metrics" for TRIALS trials (seed 11): without
the safety filter, with `[safety] enabled = true` (its defaults, the escape rule
on), with the filter but `escape = false`, and, to separate the measurement noise
from the filter, without and with the filter at `sensor.covariance = 0`. It
prints, per run: how many trials collide (bodies of robot_radius overlap), the
smallest body-centre separation, the redraws of safe starts, infeasible solves and
deadlocks, the wall time, how many trials meet C1, C2, C3 (the tolerances of
encircle.report), and with the filter every trial that misses C1 or C2, with the
reason read from its metrics (the C3 misses are counted, not listed: they are as
many without the filter). Also draws the figure docs/figures/safety-separation.png
(smallest separation over time of one trial, without and with the filter, the safe
distance drawn).

Run: python docs/scripts/safety_study.py [TRIALS]   (default 10000)
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

import encircle
from encircle.plotting import plot_min_separation
from encircle.report import HEADING_TOL, RADIUS_TOL, SPACING_TOL

SEED = 11
FIGURE = Path(__file__).resolve().parent.parent / "figures" / "safety-separation.png"


RUNS = (
    ("without safety", {"safety.enabled": False}),
    ("with safety", {"safety.enabled": True}),
    ("with safety, escape = false", {"safety.enabled": True, "safety.escape": False}),
    ("without safety, no noise", {"safety.enabled": False, "sensor.covariance": 0.0}),
    ("with safety, no noise", {"safety.enabled": True, "sensor.covariance": 0.0}),
)


def _run(updates: dict[str, object], trials: int) -> tuple[encircle.Result, float]:
    sc = encircle.load_scenario("paper-sim-case1").replace(**updates)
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


def _misses(m: dict[str, np.ndarray], sc: encircle.Scenario) -> list[str]:
    ok1, ok2, ok3 = _met(m, sc)
    out = []
    for t in np.flatnonzero(~(ok1 & ok2)):
        failed = [c for c, ok in (("C1", ok1), ("C2", ok2), ("C3", ok3)) if not ok[t]]
        why = []
        if m["safety_deadlocks"][t] > 0:
            why.append(f"deadlock ({m['safety_deadlocks'][t]:.0f} vehicles)")
        if m["safety_infeasible"][t] > 0:
            why.append(f"infeasible solves ({m['safety_infeasible'][t]:.0f})")
        if not why:
            why.append(f"slow: settling time {m['settling_time_radius'][t]:.4g} s")
        out.append(
            f"trial {t}: misses {', '.join(failed)} (C1 {m['final_max_abs_err_radius'][t]:.3g} m, "
            f"C2 {m['final_max_abs_err_spacing'][t]:.3g} rad, "
            f"C3 {m['final_max_abs_err_heading'][t]:.3g} rad); {'; '.join(why)}"
        )
    return out


def main() -> None:
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 10_000
    encircle.simulate("paper-sim-case1", trials=2, record="metrics")  # compile first
    collided = np.zeros(0, dtype=bool)
    for label, updates in RUNS:
        on = bool(updates["safety.enabled"])
        res, wall = _run(updates, trials)
        m = res.trial_metrics
        rho = res.scenario.safety.robot_radius
        print(f"{label}: {trials} trials, {wall:.1f} s")
        print(f"  trials with a collision: {int((m['collisions'] > 0).sum())}")
        if not collided.size:
            collided = m["collisions"] > 0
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
    # The figure: the first trial that collides without the filter, with and without it.
    first = int(np.flatnonzero(collided)[0])
    runs = [
        encircle.simulate(
            encircle.load_scenario("paper-sim-case1").replace(**{"safety.enabled": on}),
            seed=SEED,
            first_trial=first,
        )
        for on in (False, True)
    ]
    fig = plot_min_separation(runs, labels=["without safety", "with safety"])
    print(f"figure: trial {first}")
    fig.savefig(FIGURE, dpi=120)
    print(f"figure: {FIGURE.name}")


if __name__ == "__main__":
    main()
