"""The leaders' own estimates of the target's velocity (docs/paper-notes.md).

With `filter.target_velocity = "estimated"` each leader runs a Kalman filter of
the nearly-constant-acceleration model on its own noisy measurements
(`encircle.tracking`) and uses its estimates of the velocity, heading and turn
rate in (12) and (14). Prints, for `paper-sim-case1` and `paper-experiment`,
the mean over TRIALS trials (and the worst trial) of the C1-C3 metrics and of
the RMS error of the velocity the leaders use (`target_velocity_rmse`; for
`"filter"` the error of the derivative (35), computed here from full records;
0 for `"measured"`), for the two other modes and for the estimator at
several white-jerk densities q (`filter.jerk_density`, m^2/s^5), and the
filter's own velocity standard deviation sqrt(tr P_vv / 2) per axis at
the last sample.

Run: python docs/scripts/estimated_velocity.py
"""

from __future__ import annotations

import math
import warnings

import numpy as np

import encircle
from encircle.filters import filter_rhs
from encircle.metrics import filter_window
from encircle.plan import make_plan, time_grid
from encircle.tracking import tracking_gains

TRIALS = 20
JERKS = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4)
PRESETS = ("paper-sim-case1", "paper-experiment")


def filter_velocity_rmse(sc: encircle.Scenario) -> np.ndarray:
    """Per trial, the RMS error of the filter derivative (35) the leaders use as r_obj'.

    From a full record: (35) at each step from the recorded filter states and held
    measurements, over the leaders and the second half of the run.
    """
    res = encircle.simulate(sc, trials=TRIALS)
    plan = make_plan(sc)
    lead = plan.leaders
    xc = np.stack([res["filter_x"], res["filter_y"]], axis=-1)[:, :, lead]
    meas = np.stack([res["meas_x"], res["meas_y"]], axis=-1)[:, :, lead]
    rate = filter_rhs(plan.filt, xc.reshape(-1, lead.size, 2), meas.reshape(-1, lead.size, 2))
    err = rate.reshape(xc.shape) - plan.target.evaluate(res.time).v[None, :, None, :]
    half = filter_window(res.time)
    return np.sqrt(np.mean(np.sum(err[:, half] ** 2, axis=-1), axis=(1, 2)))


def row(sc: encircle.Scenario, label: str) -> str:
    res = encircle.simulate(sc, trials=TRIALS, record="metrics")
    m = dict(res.trial_metrics)
    if sc.filter.target_velocity == "filter":
        m["target_velocity_rmse"] = filter_velocity_rmse(sc)
    elif sc.filter.target_velocity == "measured":
        m["target_velocity_rmse"] = np.zeros(TRIALS)
    c1 = m["final_max_abs_err_radius"]
    c2 = m["final_max_abs_err_spacing"]
    c3 = m["final_max_abs_err_heading"]
    vel = m["target_velocity_rmse"]
    vtxt = "—" if np.all(np.isnan(vel)) else f"{np.mean(vel):.4f} ({np.max(vel):.4f})"
    return (
        f"| {label} | {np.mean(c1):.4f} ({np.max(c1):.4f}) | {np.mean(c2):.4f} | "
        f"{np.mean(c3):.4f} | {vtxt} |"
    )


def main() -> None:
    warnings.simplefilter("ignore")
    for name in PRESETS:
        base = encircle.load_scenario(name)
        print(f"\n{name}, {TRIALS} trials: mean (worst trial)\n")
        print("| leaders' velocity | C1 [m] | C2 [rad] | C3 [rad] | velocity RMSE [m/s] |")
        print("|---|---|---|---|---|")
        print(row(base, '`"measured"` (exact)'))
        print(row(base.replace(**{"filter.target_velocity": "filter"}), '`"filter"` (35)'))
        grid = time_grid(base)
        for q in JERKS:
            sc = base.replace(**{"filter.target_velocity": "estimated", "filter.jerk_density": q})
            gains = tracking_gains(grid.sensor_period, q, sc.covariance, grid.n_samples)
            sd = math.sqrt(gains.velocity_variance[-1] / 2.0)
            print(row(sc, f'`"estimated"`, q = {q:g} (last-sample sd {sd:.4f} m/s)'))


if __name__ == "__main__":
    main()
