"""What a user would otherwise write: ``scipy.integrate.solve_ivp`` on a hand-written RHS.

One trial of an exact-mode scenario: the right-hand side evaluates the
controller, filter and formation with the NumPy functions of
:mod:`benchmarks.numpy_reference` at each call; the held measurements make
the RHS piecewise constant in time, so the run is integrated one sensor
period at a time (RK45, ``rtol=1e-8``), reporting on the same dt grid.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from benchmarks.numpy_reference import command, derivative, on_leader_rows, operators
from encircle.plan import draw_trials, make_plan, time_grid


def solve_ivp_case(sc: Any, seed: int = 0) -> np.ndarray:
    """Integrate trial ``seed``'s run; returns the states on the dt grid, (n_t, N, 7)."""
    plan = make_plan(sc)
    ops = operators(plan)
    grid = time_grid(sc)
    period, n_samples = grid.sensor_period, grid.n_samples
    draws = draw_trials(plan, grid, seed, 0, 1)
    state = draws.state
    meas_all = on_leader_rows(plan, draws.measurements[0])  # (S, N, 2)
    shape = state.shape

    def rhs(t: float, y: np.ndarray, meas: np.ndarray) -> np.ndarray:
        ts = plan.target.evaluate(np.array([t]))
        tgt = (ts.r[0], ts.v[0], float(ts.theta[0]), float(ts.omega[0]))
        s = y.reshape(shape)
        return derivative(ops, s, command(ops, s, tgt, meas[None], None)).ravel()

    out = [state[0]]
    y = state.ravel()
    steps = round(period / sc.dt)
    for k in range(n_samples - 1):
        t0, t1 = k * period, (k + 1) * period
        grid = np.minimum(t0 + sc.dt * np.arange(1, steps + 1), t1)
        sol = solve_ivp(rhs, (t0, t1), y, t_eval=grid, args=(meas_all[k],), rtol=1e-8, atol=1e-10)
        y = sol.y[:, -1]
        out.extend(sol.y.T.reshape(-1, *shape[1:]))
    return np.asarray(out)
