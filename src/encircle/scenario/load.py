"""Where scenarios come from: a mapping, a TOML file, or a built-in preset by name."""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from .messages import did_you_mean
from .schema import ITEM_CAPS, Scenario
from .toml import read_toml

__all__ = ["load_preset", "load_scenario", "packaged_file", "packaged_names", "preset_names"]


def packaged_names(folder: str) -> list[str]:
    """Names (without ``.toml``) of the TOML files shipped in the package folder ``folder``."""
    files = (resources.files("encircle") / folder).iterdir()
    return sorted(p.name.removesuffix(".toml") for p in files if p.name.endswith(".toml"))


def packaged_file(folder: str, name: str, key: str, expected: str) -> Path:
    """Path of the TOML file ``name`` shipped in the package folder ``folder``.

    Raises
    ------
    ScenarioError
        Naming ``key`` when there is no such file; ``expected`` describes what is
        accepted and is followed by the shipped names and a "did you mean".
    """
    names = packaged_names(folder)
    if name not in names:
        hint = did_you_mean(name, names, cutoff=0.5)
        raise ScenarioError(key, f"got {name!r}, expected {expected} ({', '.join(names)}){hint}")
    return Path(str(resources.files("encircle") / folder / f"{name}.toml"))


def preset_names() -> list[str]:
    """Names of the built-in scenario presets."""
    return packaged_names("presets")


def load_preset(name: str) -> Scenario:
    """A built-in preset by name (see :func:`preset_names`)."""
    path = packaged_file("presets", name, "scenario", "a file or a preset")
    return Scenario(**read_toml(path, label=name, item_caps=ITEM_CAPS))


def load_scenario(source: Scenario | Mapping[str, Any] | str | Path) -> Scenario:
    """Build a validated :class:`Scenario`.

    Parameters
    ----------
    source : Scenario, mapping, path or preset name
        A mapping with the scenario-file schema, a path to a TOML file, or
        the name of a built-in preset (``paper-sim-case1``, ``paper-sim-case2``,
        ``paper-experiment``). A Scenario is returned as is.

    Raises
    ------
    ScenarioError
        One line naming the key path, the value and what was expected.
    """
    if isinstance(source, Scenario):
        return source
    if isinstance(source, Mapping):
        return Scenario(**dict(source))
    if isinstance(source, str | Path):
        path = Path(source)
        if path.suffix == ".toml" or path.exists():
            if not path.exists():
                raise ScenarioError("scenario", f"got {str(source)!r}, no such file")
            return Scenario(**read_toml(path, item_caps=ITEM_CAPS))
        return load_preset(str(source))
    raise ScenarioError(
        "scenario", f"got {type(source).__name__}, expected a Scenario, mapping, path or preset"
    )
