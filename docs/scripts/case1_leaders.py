"""Why leader 1 is invisible in the Case 1 filter plot (docs/paper-notes.md).

In `paper-sim-case1` the two leaders see each other, so J_1 = J_2 = {1, 2}
in (34): both filters are driven by the same sum of measurements, and the
difference of their states obeys d' = -4 k_c d. Prints the distance between
the two leaders' filter states at a few instants, the rate exp(-4 k_c t)
predicts, and the largest distance over the second half of the run
(`encircle.report.leader_estimate_spread`); then the same for the
experiment's three leaders on the path 1-2-3, whose filters do not share
their inputs.

Run: python docs/scripts/case1_leaders.py
"""

from __future__ import annotations

import math

import numpy as np

import encircle
from encircle.report import leader_estimate_spread

INSTANTS = (0.0, 0.1, 0.2, 0.5, 1.0, 2.0)


def main() -> None:
    result = encircle.simulate(encircle.load_scenario("paper-sim-case1"))
    kc = result.scenario.filter.gain
    fx, fy = result["filter_x"][0], result["filter_y"][0]
    gap = np.hypot(fx[:, 0] - fx[:, 1], fy[:, 0] - fy[:, 1])
    print("| t [s] | distance x^c_1 - x^c_2 [m] | d(0) exp(-4 k_c t) [m] |")
    print("|---|---|---|")
    for t in INSTANTS:
        k = int(np.argmin(np.abs(result.time - t)))
        predicted = gap[0] * math.exp(-4.0 * kc * result.time[k])
        print(f"| {result.time[k]:g} | {gap[k]:.3g} | {predicted:.3g} |")
    print(f"largest distance over the second half, Case 1: {leader_estimate_spread(result):.3g} m")
    experiment = encircle.simulate(encircle.load_scenario("paper-experiment"))
    print(
        "largest distance between two leaders over the second half, experiment: "
        f"{leader_estimate_spread(experiment):.3g} m"
    )


if __name__ == "__main__":
    main()
