"""The one JSON converter: NaN and infinities to null, arrays to lists, complex to pairs."""

from __future__ import annotations

import json

import numpy as np

from encircle.jsondata import to_json_data


def test_jsonable() -> None:
    value = {"a": np.array([1.0, np.nan]), "b": np.float64(np.inf), "c": 1 + 2j, 3: (np.int64(4),)}
    assert to_json_data(value) == {"a": [1.0, None], "b": None, "c": [1.0, 2.0], "3": [4]}
    json.dumps(to_json_data(value), allow_nan=False)
