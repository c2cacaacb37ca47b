"""Offline subcommands: ``suctionboard eval``, ``validate`` and ``compare``."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from . import protocol as P
from .results import ALL_SPLIT, Results


def parse_scenes(text: str) -> list[int]:
    """``"100-129,160"`` → ``[100, …, 129, 160]`` (order kept, duplicates dropped)."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            lo, hi = int(a), int(b)
            if hi < lo:
                raise argparse.ArgumentTypeError(f"bad scene range {part!r}")
            out.extend(range(lo, hi + 1))
        else:
            out.append(int(part))
    seen: set[int] = set()
    return [s for s in out if not (s in seen or seen.add(s))]


def _scenes_arg(text: str) -> list[int]:
    try:
        return parse_scenes(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"bad --scenes value {text!r}: {exc}") from exc


def format_table(results: Results) -> str:
    """A plain-text table of the metrics per split, then over all scenes (``all``)."""
    names = list(P.METRIC_NAMES)
    rows = [(k, v.metrics) for k, v in results.splits.items() if k != ALL_SPLIT] + [(ALL_SPLIT, results.splits[ALL_SPLIT].metrics)]
    head = f"{'split':<14}" + "".join(f"{n:>13}" for n in names)
    lines = [head, "-" * len(head)]
    for split, m in rows:
        lines.append(f"{split:<14}" + "".join(f"{'–':>13}" if m[n] is None else f"{100 * m[n]:>13.2f}" for n in names))
    lines.append("(values in %; AP = mean precision@k over k=1..50 and thresholds 0.2..0.8)")
    return "\n".join(lines)


def _scene_views(root: str | None, scenes: list[int] | None, camera: str) -> tuple[dict[int, int], object]:
    from .dataset import Dataset, Manifest

    if root is not None:
        ds = Dataset(root)
        manifest = ds.manifest
    else:
        manifest = Manifest.official()
        ds = None
    ids = scenes if scenes is not None else manifest.test_scenes()
    return {s: (ds.num_views(s, camera) if ds else manifest.views_per_scene) for s in ids}, manifest


def cmd_validate(args: argparse.Namespace) -> int:
    from .validate import validate_submission

    scenes, manifest = _scene_views(args.root, args.scenes, args.camera)
    report = validate_submission(args.dump, camera=args.camera, scenes=scenes, max_rows=args.max_rows,
                                 manifest=manifest)
    print(json.dumps(report.to_dict(), indent=1) if args.json else report.format_text())
    return 0 if report.ok else 1


def cmd_eval(args: argparse.Namespace) -> int:
    from .evaluate import evaluate
    from .validate import validate_submission

    if args.no_index_cache:  # read by every Dataset, the worker processes' included
        from .index_cache import ENV

        os.environ[ENV] = "off"

    scenes, manifest = _scene_views(args.root, args.scenes, args.camera)
    report = validate_submission(args.dump, camera=args.camera, scenes=scenes, max_rows=args.max_rows,
                                 manifest=manifest)
    if not report.ok:
        print(report.format_text(), file=sys.stderr)
        if not args.allow_invalid:
            print("error: invalid submission (use --allow-invalid to score it anyway, as the official code would)",
                  file=sys.stderr)
            return 1
    elif report.warnings:
        print(report.format_text(), file=sys.stderr)
    from . import kernels

    if kernels.active() is None and not args.quiet:
        print("note: scoring with the numpy path (compiled kernels " +
              ("disabled by SUCTIONBOARD_NO_KERNELS" if kernels.available() else "not built: no C compiler at install")
              + "); same results, about 5x slower", file=sys.stderr)
    ev = evaluate(args.root, args.dump, args.camera, list(scenes), workers=args.workers,
                  progress=not (args.quiet or args.json))
    if args.out:
        ev.write(args.out)
    if args.json:  # exactly what summary.json holds
        print(ev.results.to_json())
        return 0
    print(format_table(ev.results))
    if args.out:
        print(f"wrote {Path(args.out) / 'res.npy'} and {Path(args.out) / 'summary.json'}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from .aggregate import paired_difference

    a, b = np.load(_res_path(args.a)), np.load(_res_path(args.b))
    try:
        diff = paired_difference(a, b, n_boot=args.n_boot, seed=args.seed)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(diff, indent=1))
        return 0
    print(f"{'metric':<14}{'A':>9}{'B':>9}{'A-B':>9}   95% CI of A-B      P(A>B)")
    for name, d in diff.items():
        print(f"{name:<14}{100 * d['A']:>9.2f}{100 * d['B']:>9.2f}{100 * d['delta']:>+9.2f}   "
              f"[{100 * d['ci'][0]:+7.2f}, {100 * d['ci'][1]:+7.2f}]   {d['p_A_better']:.3f}")
    return 0


def _res_path(p: str) -> Path:
    path = Path(p)
    return path / "res.npy" if path.is_dir() else path


def register(sub: argparse._SubParsersAction) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--dump", required=True, help="submission folder, .zip or .tar(.gz)")
    common.add_argument("--camera", required=True, choices=P.CAMERAS)
    common.add_argument("--scenes", type=_scenes_arg, default=None, help="e.g. 100-129,160 (default: all test scenes)")
    common.add_argument("--max-rows", type=int, default=P.DEFAULT_MAX_ROWS, help="row cap per view")

    p = sub.add_parser("eval", parents=[common], help="validate and score a submission offline")
    p.add_argument("--root", required=True, help="dataset folder in the official layout")
    p.add_argument("--out", default=None, help="write OUT/res.npy and OUT/summary.json")
    p.add_argument("--workers", type=int, default=1, help="processes (parallel over scenes)")
    p.add_argument("--allow-invalid", action="store_true", help="score even if validation fails")
    p.add_argument("--no-index-cache", action="store_true",
                   help="do not read or write the on-disk index cache (see evaluator/index_cache.py)")
    p.add_argument("--quiet", "-q", "--no-progress", dest="quiet", action="store_true",
                   help="no progress bar (--no-progress: the older name)")
    p.add_argument("--json", action="store_true",
                   help="print the summary (summary.json's content) instead of the table")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("validate", parents=[common], help="check a submission's layout and contents")
    p.add_argument("--root", default=None, help="dataset folder (its manifest declares scenes and views)")
    p.add_argument("--json", action="store_true", help="machine-readable report")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("compare", help="paired comparison of two result files (ΔAP with bootstrap CI)")
    p.add_argument("a", help="res.npy (or a folder holding it)")
    p.add_argument("b", help="res.npy (or a folder holding it)")
    p.add_argument("--n-boot", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_compare)
