"""The one NaN<->null helper (``evaluator.jsonsafe.json_safe``)."""

from __future__ import annotations

import json
import math

import numpy as np

from evaluator.jsonsafe import finite_or_none, json_safe, nan_for_null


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


def test_finite_or_none_keeps_finite_numbers_only() -> None:
    assert finite_or_none(0.25) == 0.25 and finite_or_none(np.float32(0.5)) == 0.5 and finite_or_none(3) == 3.0
    assert finite_or_none("0.75") == 0.75  # a CSV / JSON cell holding a number
    assert type(finite_or_none(np.int64(2))) is float
    for bad in (float("nan"), np.inf, -math.inf, None, "", "abc", True, [1.0], {"a": 1}):
        assert finite_or_none(bad) is None, bad


def test_nan_for_null_inverts_json_safe() -> None:
    value = {"AP": float("nan"), "ci": [0.25, float("inf")], "curve": [[0.5, float("nan")]], "name": "x", "ok": True}
    back = nan_for_null(json.loads(json.dumps(json_safe(value), allow_nan=False)))
    assert back["ci"][0] == 0.25 and math.isnan(back["ci"][1]) and math.isnan(back["AP"])
    assert back["curve"][0][0] == 0.5 and math.isnan(back["curve"][0][1])
    assert back["name"] == "x" and back["ok"] is True
    assert math.isnan(nan_for_null(None)) and nan_for_null(3) == 3.0 and type(nan_for_null(3)) is float
    arr = np.asarray(nan_for_null([0.1, None, 2]), dtype=np.float64)
    assert arr[0] == 0.1 and np.isnan(arr[1]) and arr[2] == 2.0
