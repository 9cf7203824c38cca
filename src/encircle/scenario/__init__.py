"""Scenarios: the validated, frozen description of a run, and where it comes from.

* :mod:`~encircle.scenario.schema`: the spec classes and :class:`Scenario`;
* :mod:`~encircle.scenario.load`: :func:`load_scenario` from a mapping, a file or a preset;
* :mod:`~encircle.scenario.toml`: reading and writing scenario files;
* :mod:`~encircle.scenario.paths`: key paths (``vehicles.offset[0]``) parsed, walked, set;
* :mod:`~encircle.scenario.overrides`: ``--set key=value`` overrides;
* :mod:`~encircle.scenario.messages`: pydantic's errors as one-line ScenarioErrors.
"""

from __future__ import annotations

from .load import load_preset, load_scenario, preset_names
from .messages import did_you_mean
from .overrides import apply_overrides, parse_override
from .paths import format_path, parse_path, set_path, spec_at
from .schema import (
    CircleSpec,
    FilterSpec,
    FormationSpec,
    GraphSpec,
    LineSpec,
    ObstacleSpec,
    RampSpec,
    Region,
    SafetyLimits,
    SafetySpec,
    Scenario,
    SensorSpec,
    TargetSpec,
    VehiclesSpec,
    WaypointsSpec,
    default_edges,
    is_multiple,
)
from .toml import dumps_toml, read_toml

__all__ = [
    "CircleSpec",
    "FilterSpec",
    "FormationSpec",
    "GraphSpec",
    "LineSpec",
    "ObstacleSpec",
    "RampSpec",
    "Region",
    "SafetyLimits",
    "SafetySpec",
    "Scenario",
    "SensorSpec",
    "TargetSpec",
    "VehiclesSpec",
    "WaypointsSpec",
    "apply_overrides",
    "default_edges",
    "did_you_mean",
    "dumps_toml",
    "format_path",
    "is_multiple",
    "load_preset",
    "load_scenario",
    "parse_override",
    "parse_path",
    "preset_names",
    "read_toml",
    "set_path",
    "spec_at",
]
