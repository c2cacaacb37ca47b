"""The baselines' AP table: run every baseline on a dataset, validate, score, print Markdown.

    python -m evaluator.baselines.report --data DATA --work WORKDIR [--cameras realsense,kinect]
                                         [--baselines normal-std,random,oracle] [--workers N] [--json OUT]

Writes each submission to ``WORKDIR/<baseline>-<camera>/`` (overwritten) and prints, per camera, the
paper's columns (AP, AP_0.8, AP_0.4 for top-50 and top-1) per test split and over all test scenes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from evaluator.baselines.run import run_baseline
from evaluator.protocol import PAPER_METRICS, TEST_SPLITS
from evaluator.results import ALL_SPLIT


def baseline_table(data: Path, work: Path, cameras: Sequence[str], baselines: Sequence[str], workers: int = 1,
                   progress: bool = True) -> dict:
    """{camera: {baseline: {"results": Results.brief() (JSON dict), "seconds": float}}}
    (:class:`evaluator.results.Results`: ``splits`` ``all`` and each test split, each with ``metrics``).

    Raises ``RuntimeError`` if a submission does not validate.
    """
    from evaluator.dataset import load_manifest
    from evaluator.evaluate import evaluate
    from evaluator.validate import validate_submission

    manifest = load_manifest(data)
    scenes = {s: manifest.views_per_scene for s in manifest.test_scenes()}
    table: dict = {}
    for camera in cameras:
        table[camera] = {}
        for name in baselines:
            start = time.perf_counter()
            dump = run_baseline(name, data, camera, out=work / f"{name}-{camera}", workers=workers, progress=progress)
            seconds = time.perf_counter() - start
            report = validate_submission(dump, camera=camera, scenes=scenes)
            if not report.ok or report.warnings:
                raise RuntimeError(f"{name} {camera} submission is not clean:\n{report.format_text()}")
            results = evaluate(data, dump, camera, workers=workers, progress=progress, n_boot=10).results
            table[camera][name] = {"results": results.brief(), "seconds": seconds}
    return table


def format_markdown(table: dict, dataset_name: str = "") -> str:
    """One Markdown table per camera: rows (baseline, split), columns PAPER_METRICS (×100, 2 decimals)."""
    lines: list[str] = []
    for camera, per_baseline in table.items():
        lines.append(f"**{camera}**" + (f" ({dataset_name})" if dataset_name else ""))
        lines.append("")
        lines.append("| baseline | split | " + " | ".join(PAPER_METRICS) + " |")
        lines.append("|---|---|" + "---:|" * len(PAPER_METRICS))
        for name, result in per_baseline.items():
            splits = result["results"]["splits"]
            for split in [s for s in TEST_SPLITS if s in splits] + [ALL_SPLIT]:
                metrics = splits[split]["metrics"]
                cells = " | ".join("–" if metrics[m] is None else f"{100 * metrics[m]:.2f}" for m in PAPER_METRICS)
                lines.append(f"| {name} | {split} | {cells} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluator.baselines.report", description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, type=Path)
    parser.add_argument("--work", required=True, type=Path, help="folder for the submissions")
    parser.add_argument("--cameras", default="realsense,kinect")
    parser.add_argument("--baselines", default="normal-std,random,oracle")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers as JSON")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    from evaluator.dataset import load_manifest

    table = baseline_table(args.data, args.work, args.cameras.split(","), args.baselines.split(","),
                           workers=args.workers, progress=not args.no_progress)
    if args.json:
        args.json.write_text(json.dumps(table, indent=1, allow_nan=False))
    print(format_markdown(table, load_manifest(args.data).name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
