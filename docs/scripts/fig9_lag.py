"""The lag of Fig. 9 against Lemma 1's epsilon (docs/paper-notes.md, "The lag of Fig. 9").

Prints, for `paper-experiment`, each vehicle's final-window along-track offset
of r_hat_i from the virtual target (`encircle.report.along_track_offset`;
negative = behind, i.e. the x-curves of Fig. 9 below the 0.1 m line), the lag
predicted for a target at constant speed (`encircle.report.predicted_lag`),
the noise-free filter's own steady lag (k_c F)^-1 1 v with its stacked norm,
and epsilon (38); for the preset (seed 0), the mean over 40 trials, the run
without noise, and the run without noise under the continuous-time
controller (whose filter integrates each measurement held over the sensor
period).

Run: python docs/scripts/fig9_lag.py
"""

from __future__ import annotations

import numpy as np

import encircle
from encircle.filters import FilterOperators
from encircle.report import along_track_offset, predicted_lag

TRIALS = 40


def _mm(values: np.ndarray) -> str:
    return ", ".join(f"{1000 * v:.1f}" for v in values)


def main() -> None:
    sc = encircle.load_scenario("paper-experiment")
    analysis = encircle.analyze(sc)
    speed = sc.target.speed  # type: ignore[union-attr]
    ops = FilterOperators(sc.network, sc.filter.gain)
    filter_lag = np.linalg.solve(sc.filter.gain * ops.F.toarray(), np.full(ops.index.size, speed))
    print(f"filter lag (k_c F)^-1 1 v [mm]: {_mm(filter_lag)}")
    print(f"its stacked norm: {1000 * np.linalg.norm(filter_lag):.2f} mm")
    print(f"epsilon (38): {1000 * analysis.epsilon_bound:.2f} mm")
    print()
    print("| run | along-track offset [mm] | predicted [mm] |")
    print("|---|---|---|")
    predicted = _mm(predicted_lag(encircle.simulate(sc.replace(duration=1.0))))
    result = encircle.simulate(sc)
    print(f"| `paper-experiment` (seed 0) | {_mm(along_track_offset(result))} | {predicted} |")
    result = encircle.simulate(sc, trials=TRIALS)
    offsets = np.array([along_track_offset(result, k) for k in range(TRIALS)])
    spread = offsets.std(axis=0).max() / np.sqrt(TRIALS)
    print(
        f"| the same, mean of {TRIALS} trials (standard error {1000 * spread:.1f} mm) | "
        f"{_mm(offsets.mean(axis=0))} | {predicted} |"
    )
    quiet = sc.replace(**{"sensor.covariance": 0.0})
    for label, scenario in (
        ("no noise (`sensor.covariance = 0`)", quiet),
        ('no noise, continuous-time controller (`mode = "exact"`)', quiet.replace(mode="exact")),
    ):
        result = encircle.simulate(scenario)
        print(f"| {label} | {_mm(along_track_offset(result))} | {predicted} |")


if __name__ == "__main__":
    main()
