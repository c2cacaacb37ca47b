"""The one NaN<->null conversion: values made fit for strict JSON (RFC 8259 has no NaN or inf).

Undefined metrics (no scene, no view) are NaN inside the evaluator and ``null`` in every file,
database JSON column and API response; :func:`json_safe` is the only place that decides this,
:func:`finite_or_none` is its scalar form for a value of unknown type (a JSON cell, a CSV cell) and
:func:`nan_for_null` the inverse (JSON back to numbers: ``null`` -> NaN).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON-able Python: numpy scalars and arrays become ``int``/``float``/
    ``bool``/lists, mapping keys become ``str``, tuples become lists, and non-finite floats
    (NaN, ±inf) become ``None``. Anything else is returned unchanged."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def finite_or_none(value: Any) -> float | None:
    """``value`` as a finite ``float``, else None: NaN, ±inf, None, a bool, a non-numeric string or
    any other non-number (what JSON ``null`` / an empty CSV cell stands for)."""
    if value is None or isinstance(value, (bool, np.bool_)):
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def nan_for_null(value: Any) -> Any:
    """The inverse of :func:`json_safe` for metric values read from JSON: ``None`` becomes NaN,
    numbers become ``float``, lists (and tuples) and mappings are converted item by item, and
    anything else (strings, bools) is returned unchanged. ``nan_for_null(json_safe(x))`` gives
    the finite values of ``x`` back and NaN for each non-finite one."""
    if value is None:
        return math.nan
    if isinstance(value, (bool, np.bool_, str)):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    if isinstance(value, Mapping):
        return {k: nan_for_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [nan_for_null(v) for v in value]
    return value
