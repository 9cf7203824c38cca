"""The package's public surface: one list of names, loaded on first use, light to import."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import encircle

SRC = Path(encircle.__file__).resolve().parent.parent

#: Modules that ``import encircle`` must not load (they load on first use).
HEAVY = (
    "matplotlib",
    "xarray",
    "dask",
    "distributed",
    "scipy",
    "control",
    "numba",
    "encircle.plotting",
    "encircle.report",
    "encircle.analysis",
    "encircle.io",
    "encircle.kernels",
    "encircle.runtime",
    "encircle.cli",
)


def _fresh(code: str) -> Any:
    """Run ``code`` (which prints a JSON document) in a fresh interpreter; its document."""
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONPATH": str(SRC), "PATH": ""},
        timeout=120,
    )
    return json.loads(done.stdout)


def _loaded(prefixes: tuple[str, ...]) -> str:
    return (
        "import json, sys\n"
        f"prefixes = {list(prefixes)!r}\n"
        "loaded = sorted(p for p in prefixes if any(m == p or m.startswith(p + '.') "
        "for m in sys.modules))\n"
    )


def test_import_is_light_and_names_load_on_first_use() -> None:
    code = (
        "import encircle\n"
        + _loaded(HEAVY)
        + "before = loaded\n"
        + "f = encircle.plot_result\n"
        + _loaded(("encircle.plotting", "matplotlib"))
        + "print(json.dumps({'before': before, 'after': loaded, 'name': f.__module__}))\n"
    )
    out = _fresh(code)
    assert out["before"] == []
    assert out["after"] == ["encircle.plotting", "matplotlib"]
    assert out["name"] == "encircle.plotting"


def test_every_public_name_is_listed_and_resolves() -> None:
    assert set(encircle.__all__) <= set(dir(encircle))
    assert len(encircle.__all__) == len(set(encircle.__all__))
    for name in encircle.__all__:
        assert getattr(encircle, name) is not None, name
    with pytest.raises(AttributeError):
        encircle.no_such_name  # noqa: B018


def test_functions_named_like_their_modules_stay_functions() -> None:
    # Importing the submodules first must not replace the functions by the modules.
    code = (
        "import json, encircle.simulate, encircle.sweep, encircle\n"
        "import encircle.report\n"
        "print(json.dumps([callable(encircle.simulate), callable(encircle.sweep), "
        "encircle.simulate.__module__, encircle.sweep.__name__]))\n"
    )
    assert _fresh(code) == [True, True, "encircle.simulate", "sweep"]
    from encircle.simulate import simulate
    from encircle.sweep import sweep

    assert encircle.simulate is simulate and encircle.sweep is sweep


def test_version_is_the_installed_one() -> None:
    from importlib.metadata import version

    assert encircle.__version__ == version("encircle")
