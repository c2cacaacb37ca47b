"""The AP table's Markdown layout."""

from __future__ import annotations

from evaluator.baselines.report import format_markdown
from evaluator.protocol import METRIC_NAMES, PAPER_METRICS


def test_format_markdown_rows_and_percentages() -> None:
    metrics = {name: 0.1234 for name in METRIC_NAMES}
    table = {"kinect": {"random": {"per_split": {"test_novel": metrics, "test_seen": metrics}, "overall": metrics}}}
    text = format_markdown(table, "tiny")
    lines = text.splitlines()
    assert lines[0] == "**kinect** (tiny)"
    assert lines[2] == "| baseline | split | " + " | ".join(PAPER_METRICS) + " |"
    body = [line for line in lines if line.startswith("| random")]
    assert [line.split(" | ")[1] for line in body] == ["test_seen", "test_novel", "all"]  # split order fixed
    assert body[0].count("12.34") == len(PAPER_METRICS)
