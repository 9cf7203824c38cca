"""Measure the readings of (25)-(26) on paper-sim-case2 (the table in docs/paper-notes.md).

Run: python docs/scripts/formation_readings.py
"""

from __future__ import annotations

import numpy as np

import encircle

ROWS = [
    ("mean", "mean", 0.5),
    ("mean", "mean", 2.0),
    ("sum", "sum", 0.5),
    ("sum", "sum", 2.0),
    ("mean", "reference", 0.5),
    ("reference", "mean", 0.5),
    ("reference", "reference", 0.5),
]


def main() -> None:
    base = encircle.load_scenario("paper-sim-case2")
    print("| heading_rule | speed_rule | tau [s] | mean speed [m/s] | C1 [m] | C3 [rad] |")
    print("|---|---|---|---|---|---|")
    for heading, speed, tau in ROWS:
        sc = base.replace(
            **{
                "formation.heading_rule": heading,
                "formation.speed_rule": speed,
                "formation.tau": tau,
            }
        )
        r = encircle.simulate(sc)
        last = r.time >= r.time[-1] - 10.0
        mean_speed = np.hypot(r["u_x"][0, last], r["u_y"][0, last]).mean()
        m = r.metrics
        print(
            f"| {heading} | {speed} | {tau} | {mean_speed:.3f} | "
            f"{m['final_max_abs_err_radius']:.3f} | {m['final_max_abs_err_heading']:.2f} |"
        )


if __name__ == "__main__":
    main()
