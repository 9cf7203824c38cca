"""encircle: cooperative target-enclosing by nonholonomic vehicles with consensus filters.

The public API is what this module exports; submodules are documented as
reference for the mathematics, and their other names are private.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .control import max_stable_sample_period, sampled_spectral_radius
from .errors import (
    EncircleError,
    EncircleWarning,
    GraphError,
    InputError,
    NotRecordedError,
    NumericalError,
    ResultFileError,
    ScenarioError,
    SchedulerError,
    UnstableSettingError,
)
from .graph import TARGET, Graph
from .results import Result, load_result
from .scenario import Scenario, apply_overrides, load_scenario
from .simulate import simulate

# The function ``sweep`` shares its name with its module, so it is bound eagerly
# (the module itself imports neither dask nor xarray until a sweep runs).
from .sweep import load_sweep, sweep
from .targets import (
    CallableTarget,
    CircleTarget,
    LineTarget,
    RampTarget,
    Target,
    TargetState,
    WaypointsTarget,
)

if TYPE_CHECKING:
    from .analysis import (
        Analysis,
        FilterFrequencyResponse,
        FilterRun,
        analyze,
        filter_frequency_response,
        filter_transfer_function,
        simulate_filter,
    )
    from .plotting import animate, plot_result
    from .report import reproduce

__version__ = "0.1.0"

# Loaded on first use so that ``import encircle`` stays light: figures and the
# report import matplotlib, the analysis scipy.linalg and python-control.
_LAZY = {
    "Analysis": "analysis",
    "FilterFrequencyResponse": "analysis",
    "FilterRun": "analysis",
    "analyze": "analysis",
    "filter_frequency_response": "analysis",
    "filter_transfer_function": "analysis",
    "simulate_filter": "analysis",
    "animate": "plotting",
    "plot_result": "plotting",
    "reproduce": "report",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "TARGET",
    "Analysis",
    "CallableTarget",
    "CircleTarget",
    "EncircleError",
    "EncircleWarning",
    "FilterFrequencyResponse",
    "FilterRun",
    "Graph",
    "GraphError",
    "InputError",
    "LineTarget",
    "NotRecordedError",
    "NumericalError",
    "RampTarget",
    "Result",
    "ResultFileError",
    "Scenario",
    "ScenarioError",
    "SchedulerError",
    "Target",
    "TargetState",
    "UnstableSettingError",
    "WaypointsTarget",
    "__version__",
    "analyze",
    "animate",
    "apply_overrides",
    "filter_frequency_response",
    "filter_transfer_function",
    "load_result",
    "load_scenario",
    "load_sweep",
    "max_stable_sample_period",
    "plot_result",
    "reproduce",
    "sampled_spectral_radius",
    "simulate",
    "simulate_filter",
    "sweep",
]
