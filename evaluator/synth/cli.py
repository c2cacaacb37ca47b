"""``suctionboard synth``: generate a synthetic benchmark, export its public part, print realism stats.

    suctionboard synth [--out DIR] --preset {tiny,mini,standard,full} --seed S [--eval-only]
    suctionboard synth export-public --data DIR --out PUBLIC
    suctionboard synth stats --data DIR [--camera realsense] [--max-per-object 400]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from evaluator.synth.presets import PRESETS

ACTIONS = ("generate", "export-public", "stats")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth", help="synthetic SuctionNet-style benchmark: generate / export-public / stats",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("action", nargs="?", choices=ACTIONS, default="generate",
                   help="what to do (default: generate)")
    p.add_argument("--out", help="output folder (generate: default var/synth-<preset>-seed<S>; export-public)")
    p.add_argument("--data", help="dataset folder (export-public, stats)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="tiny", help="benchmark size (generate)")
    p.add_argument("--seed", type=int, default=0, help="random seed (generate)")
    p.add_argument("--eval-only", action="store_true",
                   help="generate: only what the evaluator reads (models, dense clouds, annotations, poses), no images")
    p.add_argument("--camera", default="realsense", help="camera for stats")
    p.add_argument("--max-per-object", type=int, default=400, help="stats: candidates sampled per object")
    p.add_argument("--json", action="store_true", help="stats: print JSON instead of the table")
    p.add_argument("--quiet", "-q", "--no-progress", dest="quiet", action="store_true",
                   help="no progress bars (--no-progress: the older name)")
    p.set_defaults(func=run)


def _need(args: argparse.Namespace, *names: str) -> bool:
    missing = [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) is None]
    if missing:
        print(f"error: synth {args.action} needs {', '.join(missing)}", file=sys.stderr)
        return False
    return True


def run(args: argparse.Namespace) -> int:
    progress = not args.quiet
    if args.action == "generate":
        from evaluator.synth import generate

        if args.out is None:
            args.out = f"var/synth-{args.preset}-seed{args.seed}"

        t0 = time.perf_counter()
        out = generate(args.out, preset=args.preset, seed=args.seed, progress=progress, eval_only=args.eval_only)
        size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
        print(f"wrote {out} ({args.preset}{', eval-only' if args.eval_only else ''}, seed {args.seed}) "
              f"in {time.perf_counter() - t0:.1f} s, {size / 2**30:.2f} GiB")
        return 0
    if args.action == "export-public":
        if not _need(args, "data", "out"):
            return 2
        from evaluator.synth.export import export_public

        try:
            out = export_public(args.data, args.out, progress=progress)
        except (FileExistsError, FileNotFoundError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print(f"wrote public export {out}")
        return 0
    if not _need(args, "data"):
        return 2
    from evaluator.synth.stats import format_table, realism_stats

    stats = realism_stats(args.data, camera=args.camera, max_per_object=args.max_per_object, progress=progress)
    print(json.dumps(stats, indent=2) if args.json else format_table(stats))
    return 0
