"""``suctionboard baseline {normal-std,random,oracle,surface-noise}``: write a baseline submission for a dataset."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from evaluator.baselines.run import BASELINES, run_baseline
from evaluator.cli import parse_scenes
from evaluator.dataset import DatasetError
from evaluator.protocol import CAMERAS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "baseline",
        help="write a baseline submission (normal-std, random, oracle, surface-noise) in the official dump layout",
        description="Write a baseline submission: "
        + "; ".join(f"{name}: {text}" for name, text in BASELINES.items()),
    )
    parser.add_argument("method", choices=list(BASELINES), help="which baseline")
    parser.add_argument("--data", required=True, type=Path, help="dataset root (with benchmark.json)")
    parser.add_argument("--camera", required=True, choices=list(CAMERAS), help="which camera's views")
    parser.add_argument("--scenes", default=None, type=parse_scenes,
                        help="scene ids, e.g. 100-129,160 (default: the dataset's test scenes)")
    parser.add_argument("--out", required=True, type=Path, help="output folder (the dump root)")
    parser.add_argument("--workers", type=int, default=1, help="processes (one scene each)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random, oracle and surface-noise baselines")
    parser.add_argument("--quiet", "-q", "--no-progress", dest="quiet", action="store_true",
                        help="no progress bar (--no-progress: the older name)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object (implies --quiet)")
    parser.set_defaults(func=handle)


def handle(args: argparse.Namespace) -> int:
    try:
        out = run_baseline(
            args.method, args.data, args.camera, args.scenes, out=args.out, workers=args.workers,
            progress=not (args.quiet or args.json), seed=args.seed,
        )
    except (ValueError, OSError, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        import json

        files = sum(1 for _ in Path(out).rglob("*.npz"))
        print(json.dumps({"method": args.method, "camera": args.camera, "out": str(out), "views": files}))
        return 0
    print(f"wrote {args.method} submission to {out}")
    return 0
