"""The list view's ``summary``: the stored :meth:`evaluator.results.Results.brief`, checked on the way out."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from evaluator.protocol import METRIC_NAMES
from evaluator.results import build_results
from server.disclosure import EVERYTHING, Policy
from server.submissions import summary_of


def test_summary_of_serves_the_stored_brief_and_drops_an_older_layout() -> None:
    brief = build_results(np.full((2, 1, 50, 4), 0.25), [100, 160], n_boot=0).brief()
    out = summary_of(SimpleNamespace(summary=brief), Policy(EVERYTHING))  # type: ignore[arg-type]
    assert out is not None and out["splits"]["all"]["metrics"]["AP"] == 0.25
    assert out["scenes"] is None and out["splits"]["test_novel"]["curve"] is None
    legacy = {"overall": dict.fromkeys(METRIC_NAMES, 0.25), "per_split": {}}
    assert summary_of(SimpleNamespace(summary=legacy), Policy(EVERYTHING)) is None  # type: ignore[arg-type]
    assert summary_of(SimpleNamespace(summary=None), Policy(EVERYTHING)) is None  # type: ignore[arg-type]
