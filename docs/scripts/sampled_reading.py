"""The sampled reading of the experiment's controller, checked (docs/paper-notes.md).

The experiment's robots are driven by one controller board, which could solve
the laws' algebraic loop M U = q at every tick. This script compares, per
coordinate and with ideal integrators r_vv(k+1) = r_vv(k) + T_s u(k):

* the sampled reading (each vehicle uses its neighbours' inputs of the
  previous tick): the spectral radius of `encircle.control.tick_map`;
* an exact solve held over the period: u(k) = M^-1 q(k), so
  e(k+1) = (I - T_s M^-1 K M) e(k);

for the experiment and for the simulation's gains and graph, and then runs
`paper-experiment` both as the sampled preset and with `mode = "exact"` (the
continuous-time controller) to compare C1-C3.

Run: python docs/scripts/sampled_reading.py
"""

from __future__ import annotations

import numpy as np

import encircle
from encircle.control import max_stable_sample_period, sampled_spectral_radius


def held_exact_radius(scenario: encircle.Scenario, period: float) -> float:
    """Spectral radius of e -> (I - T_s M^-1 K M) e."""
    m = scenario.network.grounded_laplacian.toarray()
    k = np.diag(scenario.vehicles.gains)
    step = np.eye(m.shape[0]) - period * np.linalg.solve(m, k @ m)
    return float(np.max(np.abs(np.linalg.eigvals(step))))


def held_exact_max_period(scenario: encircle.Scenario) -> float:
    """Largest stable period of the held exact solve: |1 - T_s k_i| < 1, T_s < 2 / max k_i."""
    return 2.0 / float(np.max(scenario.vehicles.gains))


def main() -> None:
    print("| setting | T_s [s] | rho, previous-tick inputs | rho, exact solve held |")
    print("|---|---|---|---|")
    for name in ("paper-experiment", "paper-sim-case1"):
        sc = encircle.load_scenario(name)
        for period in (0.2, 0.05):
            delayed = sampled_spectral_radius(sc.network, sc.vehicles.gains, period)
            held = held_exact_radius(sc, period)
            print(f"| `{name}` | {period:g} | {delayed:.4f} | {held:.4f} |")
        best = max_stable_sample_period(sc.network, sc.vehicles.gains)
        print(
            f"largest stable T_s of `{name}`: {best:.4g} s with previous-tick inputs, "
            f"{held_exact_max_period(sc):.4g} s with the exact solve held"
        )
    print()
    print("| `paper-experiment` controller | C1 [m] | C2 [rad] | C3 [rad] | filter RMSE [m] |")
    print("|---|---|---|---|---|")
    sc = encircle.load_scenario("paper-experiment")
    for label, run in (("sampled at 0.2 s", sc), ("exact (continuous)", sc.replace(mode="exact"))):
        m = encircle.simulate(run).metrics
        print(
            f"| {label} | {m['final_max_abs_err_radius']:.4f} | "
            f"{m['final_max_abs_err_spacing']:.4f} | {m['final_max_abs_err_heading']:.4f} | "
            f"{m['filter_rmse']:.4f} |"
        )


if __name__ == "__main__":
    main()
