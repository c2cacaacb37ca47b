"""The AP table's Markdown layout."""

from __future__ import annotations

from evaluator.baselines.report import format_markdown
from evaluator.protocol import METRIC_NAMES, PAPER_METRICS
from evaluator.results import Results


def test_format_markdown_rows_and_percentages() -> None:
    metrics = {name: 0.1234 for name in METRIC_NAMES}
    block = {"metrics": metrics, "n_scenes": 1}
    results = Results(splits={"all": block, "test_seen": block, "test_novel": block}).brief()
    table = {"kinect": {"random": {"results": results, "seconds": 1.0}}}
    text = format_markdown(table, "tiny")
    lines = text.splitlines()
    assert lines[0] == "**kinect** (tiny)"
    assert lines[2] == "| baseline | split | " + " | ".join(PAPER_METRICS) + " |"
    body = [line for line in lines if line.startswith("| random")]
    assert [line.split(" | ")[1] for line in body] == ["test_seen", "test_novel", "all"]  # split order fixed
    assert body[0].count("12.34") == len(PAPER_METRICS)
