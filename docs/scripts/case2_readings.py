"""Case 2 both ways, and its sensitivity to tau (the tables in docs/paper-notes.md).

For the documented reading (`paper-sim-case2`: the ramp 0.0012 t on [0, 50] s)
and the ramp-then-hold reading (`paper-sim-case2-hold`: 0.06 m/s from
t = 50 s on, 80 s), and for each low-pass time constant tau, prints C1-C3
(worst vehicle, mean over the last 10 % of the run) and each vehicle's
bearing about the virtual target relative to the target's heading at the end
of the run (`encircle.report.final_bearings`), next to a_i exp(-k_r v) at the
final speed (`encircle.report.compressed_angles`). Last, the slowest mode of
D^-1 M = I - D^-1 A_f on the Case 2 graph: the reference rules are chains of
low-pass states over the graph, anchored at the leaders, whose slowest time
constant is tau divided by it.

Run: python docs/scripts/case2_readings.py
"""

from __future__ import annotations

import numpy as np

import encircle
from encircle.report import compressed_angles, final_bearings

PRESETS = ("paper-sim-case2", "paper-sim-case2-hold")
TAUS = (0.25, 0.5, 1.0, 2.0, 5.0)


def _degrees(values: object) -> str:
    return ", ".join(f"{v:.0f}" for v in values)  # type: ignore[attr-defined]


def main() -> None:
    print("| preset | tau [s] | C1 [m] | C2 [rad] | C3 [rad] | final bearings [deg] |")
    print("|---|---|---|---|---|---|")
    nominal: dict[str, str] = {}
    for name in PRESETS:
        base = encircle.load_scenario(name)
        for tau in TAUS:
            r = encircle.simulate(base.replace(**{"formation.tau": tau}))
            m = r.metrics
            print(
                f"| `{name}` | {tau:g} | {m['final_max_abs_err_radius']:.3f} | "
                f"{m['final_max_abs_err_spacing']:.2f} | {m['final_max_abs_err_heading']:.2f} | "
                f"{_degrees(final_bearings(r))} |"
            )
            nominal[name] = _degrees(compressed_angles(r))
    for name, text in nominal.items():
        print(f"a_i exp(-k_r v) at the end of `{name}`: {text} deg")
    graph = encircle.load_scenario(PRESETS[0]).network
    chain = graph.grounded_laplacian.toarray() / graph.in_degree[:, None]
    slowest = float(np.min(np.linalg.eigvals(chain).real))
    print(f"slowest mode of D^-1 M: {slowest:.4f}; time constant tau / {slowest:.4f}")
    for tau in TAUS:
        print(f"  tau = {tau:g} s: {tau / slowest:.3g} s")


if __name__ == "__main__":
    main()
