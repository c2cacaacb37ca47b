"""Facts the pages' JavaScript needs, taken from their one Python home and rendered by
``base.html`` as a JSON block that ``common.js`` exposes as ``window.SB`` (``SB.metrics``,
``SB.thresholds``, ``SB.terminal``, …), so no template or script hard-codes them."""

from __future__ import annotations

from typing import Any

from evaluator.protocol import (
    METRIC_NAMES, NO_SUCTION, OUTCOMES, PAPER_METRICS, PROTOCOL_ID, TEST_SPLITS, THRESHOLDS, TOP_K,
)
from evaluator.results import ALL_SPLIT
from server.models import RESULT_SPLITS, STATUSES, TERMINAL_STATUSES


def failure_labels() -> list[list[str]]:
    """``[[name, label], ...]`` of a split's ``failures`` counts, worst first: the protocol's
    outcomes (``evaluator.protocol.OUTCOMES``, best first) reversed, then the empty slots
    (``NO_SUCTION``)."""
    return [[name, name.replace("_", " ")] for name in reversed(OUTCOMES)] + [[NO_SUCTION, "no suction"]]


def page_constants() -> dict[str, Any]:
    """``{"protocolId", "metrics", "paperMetrics", "thresholds", "topK", "statuses", "terminal",
    "allSplit", "testSplits", "resultSplits", "failures"}``: metric names (``evaluator.protocol``),
    quality thresholds (fractions of the ideal score), k of precision@k, submission states and the
    terminal ones in lifecycle order (``server.models``), the split names of
    :class:`evaluator.results.Results` (``resultSplits``: ``all`` then the test splits, as stored
    and as the leaderboard offers them) and :func:`failure_labels`."""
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
        "resultSplits": list(RESULT_SPLITS),
        "failures": failure_labels(),
    }
