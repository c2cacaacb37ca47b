"""The one NaN<->null conversion: values made fit for strict JSON (RFC 8259 has no NaN or inf).

Undefined metrics (no scene, no view) are NaN inside the evaluator and ``null`` in every file,
database JSON column and API response; :func:`json_safe` is the only place that decides this.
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
