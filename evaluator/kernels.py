"""The optional compiled loops (``evaluator._kernels``, built from ``_kernels.c`` by ``setup.py``).

They run the greedy NMS (PROTOCOL.md §4.1), the nearest-object search (§4.2), the cup collision
(§4.4) and the seal rim profile (§4.5) point by point in C with the numpy code's float64
arithmetic. When the extension is not built (no C compiler at install
time) or ``SUCTIONBOARD_NO_KERNELS=1`` is set, the evaluator uses its vectorised numpy path
instead: same decisions and scores, about five times slower. The tests run both and compare them.

Each compiled function checks its arguments itself before it releases the GIL (buffer format,
itemsize, shape, C-contiguity, consistent lengths, indices in range, offsets monotone): a wrong
call raises a ``ValueError`` naming the argument (``tests/evaluator/test_kernels_checks.py``).
The callers convert their arrays with ``np.ascontiguousarray(..., dtype=...)``; nothing here
catches those errors or falls back to numpy on them.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

try:
    from . import _kernels as _compiled
except ImportError:  # pragma: no cover - exercised on machines without a compiler
    _compiled = None

_enabled = os.environ.get("SUCTIONBOARD_NO_KERNELS", "").lower() not in ("1", "true", "yes")


def available() -> bool:
    """Whether the compiled extension is built and importable."""
    return _compiled is not None


def active():
    """The compiled module when it is available and enabled, else ``None`` (use numpy)."""
    return _compiled if (_enabled and _compiled is not None) else None


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Within the block, every step uses its numpy path (for comparisons and benchmarks)."""
    global _enabled
    before, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = before
