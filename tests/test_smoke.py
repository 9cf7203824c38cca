"""The package imports and the demo scenario encloses the target."""

from __future__ import annotations

import encircle


def test_default_scenario_encloses_target() -> None:
    result = encircle.simulate({"duration": 20.0})
    m = result.metrics
    assert m["final_max_abs_err_radius"] is not None
    assert m["final_max_abs_err_radius"] < 1e-6
    assert m["settling_time_radius"] is not None
