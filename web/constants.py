"""Facts the pages' JavaScript needs, taken from their one Python home and rendered by
``base.html`` as a JSON block that ``common.js`` exposes as ``window.SB`` (``SB.metrics``,
``SB.thresholds``, ``SB.terminal``, …), so no template or script hard-codes them."""

from __future__ import annotations

from typing import Any

from evaluator.protocol import METRIC_NAMES, PAPER_METRICS, PROTOCOL_ID, TEST_SPLITS, THRESHOLDS, TOP_K
from evaluator.results import ALL_SPLIT
from server.models import STATUSES, TERMINAL_STATUSES


def page_constants() -> dict[str, Any]:
    """``{"protocolId", "metrics", "paperMetrics", "thresholds", "topK", "statuses", "terminal",
    "allSplit", "testSplits"}``: metric names (``evaluator.protocol``), quality thresholds (fractions
    of the ideal score), k of precision@k, submission states and the terminal ones in lifecycle order
    (``server.models``), and the split names of :class:`evaluator.results.Results`."""
    return {
        "protocolId": PROTOCOL_ID,
        "metrics": list(METRIC_NAMES),
        "paperMetrics": list(PAPER_METRICS),
        "thresholds": list(THRESHOLDS),
        "topK": TOP_K,
        "statuses": list(STATUSES),
        "terminal": [s for s in STATUSES if s in TERMINAL_STATUSES],
        "allSplit": ALL_SPLIT,
        "testSplits": list(TEST_SPLITS),
    }
