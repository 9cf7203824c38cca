"""encircle: cooperative target-enclosing by nonholonomic vehicles with consensus filters.

The public API is what this module exports; submodules are documented as
reference for the mathematics, and their other names are private.
"""

from __future__ import annotations

from .control import max_stable_sample_period, sampled_spectral_radius
from .errors import (
    EncircleError,
    EncircleWarning,
    GraphError,
    NumericalError,
    ScenarioError,
    UnstableSettingError,
)
from .graph import TARGET, Graph
from .results import Result
from .scenario import Scenario, load_scenario
from .simulate import simulate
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

__version__ = "0.1.0"

__all__ = [
    "TARGET",
    "CallableTarget",
    "CircleTarget",
    "EncircleError",
    "EncircleWarning",
    "Graph",
    "GraphError",
    "LineTarget",
    "NumericalError",
    "RampTarget",
    "Result",
    "Scenario",
    "ScenarioError",
    "Target",
    "TargetState",
    "UnstableSettingError",
    "WaypointsTarget",
    "__version__",
    "load_scenario",
    "load_sweep",
    "max_stable_sample_period",
    "sampled_spectral_radius",
    "simulate",
    "sweep",
]
