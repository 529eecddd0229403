"""blfrun/core/files.py's JSON writer: non-finite floats become null wherever they are, numpy values are plain JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from blfrun.core.files import _finite, json_text


@pytest.mark.parametrize(
    "data",
    [
        {"a": 1.5, "b": [1, 2.25, "x"], "c": {"d": np.float64(0.1), "e": np.arange(3.0)}, "f": (1.0, None)},
        {"a": math.nan, "b": [1.0, math.inf], "c": {"d": np.float64(-np.inf), "e": np.array([1.0, np.nan])}},
        [np.float32(0.5), np.int64(3), {"k": [np.nan]}],
    ],
)
def test_json_text_writes_null_for_non_finite_and_plain_numbers(data):
    for indent in (2, None):
        text = json_text(data, indent=indent)
        assert text == json.dumps(_finite(data), indent=indent, default=lambda o: o.tolist() if hasattr(o, "tolist")
                                  else o.item(), allow_nan=False)  # fmt: skip
        assert "NaN" not in text and "Infinity" not in text
    back = json.loads(json_text(data))
    if isinstance(data, dict) and isinstance(data["a"], float) and math.isnan(data["a"]):
        assert back["a"] is None and back["b"] == [1.0, None] and back["c"] == {"d": None, "e": [1.0, None]}
