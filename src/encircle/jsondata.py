"""Plain JSON data from the values a run produces: the one converter of the package.

Every JSON file encircle writes (``metrics.json``, ``encircle check --json``,
sweep manifests and cell files) goes through :func:`to_json_data`, so they
agree on what a NaN, an array or a complex number becomes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["to_json_data"]


def to_json_data(value: Any) -> Any:
    """Plain JSON data: arrays to lists, NaN and infinities to ``None``, complex to [re, im].

    Mappings become dicts with string keys, tuples and lists become lists and
    NumPy scalars become Python numbers. The result passes
    ``json.dumps(..., allow_nan=False)``.
    """
    if isinstance(value, dict):
        return {str(k): to_json_data(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_json_data(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_json_data(value.tolist())
    if isinstance(value, np.generic):
        return to_json_data(value.item())
    if isinstance(value, complex):
        return [to_json_data(value.real), to_json_data(value.imag)]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
