"""``python -m encircle``: simulate the paper's Case 1 and print the C1-C3 metrics."""

from __future__ import annotations

import sys

from .metrics import SUMMARY_METRICS
from .scenario import load_scenario
from .simulate import simulate


def main() -> int:
    scenario = load_scenario(
        {
            "name": "paper-sim-case1",
            "duration": 50.0,
            "dt": 0.01,
            "vehicles": {"count": 6, "offset": [0.2, 0.0], "gain": 1.5},
            "formation": {"kind": "circle", "radius": 2.0},
            "target": {"motion": "line", "speed": 0.06},
            "filter": {"enabled": True, "gain": 5.0},
            "sensor": {"covariance": 0.01, "period": 0.2},
        }
    )
    result = simulate(scenario)
    leaders = list(result.scenario.network.leaders)
    print(f"{scenario.name}: {scenario.vehicles.count} vehicles, leaders {leaders}")
    for metric in SUMMARY_METRICS:
        value = result.metrics[metric.name]
        shown = "never" if value is None else f"{value:.4g} {metric.unit}"
        print(f"  {metric.name:28s} {shown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
