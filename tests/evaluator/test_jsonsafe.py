"""The one NaN<->null helper (``evaluator.jsonsafe.json_safe``)."""

from __future__ import annotations

import json
import math

import numpy as np

from evaluator.jsonsafe import json_safe


def test_non_finite_floats_become_null_everywhere() -> None:
    value = {"a": float("nan"), "b": [1.5, float("inf"), (np.float32(-np.inf), np.float64(2.0))],
             "c": np.array([[np.nan, 0.25]]), 3: {"d": -math.inf}}
    out = json_safe(value)
    assert out == {"a": None, "b": [1.5, None, [None, 2.0]], "c": [[None, 0.25]], "3": {"d": None}}
    json.dumps(out, allow_nan=False)  # strict JSON


def test_numpy_scalars_become_plain_python() -> None:
    out = json_safe({"i": np.int64(7), "b": np.bool_(True), "f": np.float32(0.5), "s": "x", "n": None, "t": True})
    assert out == {"i": 7, "b": True, "f": 0.5, "s": "x", "n": None, "t": True}
    assert [type(out[k]) for k in ("i", "b", "f", "t")] == [int, bool, float, bool]
