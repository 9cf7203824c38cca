"""The Result container: signals, metrics from the registry, the xarray view."""

from __future__ import annotations

from typing import Any

import pytest

import encircle
from cases import small
from encircle.layout import ERROR_VARS, TARGET_VARS, UNITS, VEHICLE_VARS
from encircle.metrics import METRICS, SUMMARY_METRICS

SMALL: dict[str, Any] = small()


@pytest.fixture(scope="module")
def metrics_only() -> encircle.Result:
    return encircle.simulate(SMALL, trials=3, record="metrics")


def test_metrics_only_result_refuses_signals_in_a_sentence(metrics_only: encircle.Result) -> None:
    assert not metrics_only.has_signals
    for name in ("x", "filter_y", "err_radius"):
        with pytest.raises(
            encircle.NotRecordedError, match=f"^{name}: this result kept only metrics"
        ):
            metrics_only[name]
    with pytest.raises(encircle.NotRecordedError) as info:
        _ = metrics_only.errors
    # A NotRecordedError is a KeyError whose text is a sentence, not a quoted key.
    assert isinstance(info.value, KeyError)
    assert not str(info.value).startswith(("'", '"'))
    # The target variables were kept.
    assert metrics_only["target_x"].shape == metrics_only.time.shape


def test_unknown_variable_is_named() -> None:
    result = encircle.simulate({**SMALL, "duration": 0.2})
    with pytest.raises(encircle.NotRecordedError, match="'speed' is not a variable of a result"):
        result["speed"]


def test_metrics_have_the_registry_names() -> None:
    result = encircle.simulate({**SMALL, "duration": 0.5})
    assert set(result.metrics) == {m.name for m in SUMMARY_METRICS}


def test_xarray_units_come_from_layout_and_registry(metrics_only: encircle.Result) -> None:
    full = encircle.simulate({**SMALL, "duration": 0.5}, trials=2).to_xarray()
    for name in (*VEHICLE_VARS, *ERROR_VARS, *TARGET_VARS):
        assert (full[name].attrs["units"], full[name].attrs["long_name"]) == UNITS[name]
    summary = metrics_only.to_xarray()
    for var in summary.data_vars:
        name = str(var)
        expected = UNITS[name] if name in UNITS else (METRICS[name].unit, METRICS[name].long_name)
        assert (summary[var].attrs["units"], summary[var].attrs["long_name"]) == expected
    assert {f"quantile_{e}" for e in ERROR_VARS} <= set(map(str, summary.data_vars))
    assert summary["trial"].values.tolist() == metrics_only.trial_numbers.tolist()
