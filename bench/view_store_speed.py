"""One pass for the validator and the scorer: what validation costs per member (alone, and while
writing the worker's view store), and what the scorer pays per view to get its rows from the store
vs from the archive. Prints figures, then one JSON line.

    .venv/bin/python bench/view_store_speed.py SUBMISSION.zip --camera realsense \\
        [--scenes N] [--load-scenes K] [--baseline-tree DIR]

``--baseline-tree`` is another checkout of the project (e.g. ``git archive <rev> evaluator | tar -x
-C DIR``): its validator is timed on the same archive in the same run (a subprocess), so the
before/after figures share the machine's load. CPU seconds (process time) are quoted beside wall.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

_TIME_VALIDATOR = """
import sys, time, json
from evaluator.validate import validate_submission
from evaluator.submission import open_submission, parse_member
archive, camera, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
with open_submission(archive) as r:
    scenes = sorted({p[1] for p in map(parse_member, r.members()) if p and p[2] == camera})[:n]
    views = {}
    for m in r.members():
        p = parse_member(m)
        if p and p[1] in scenes and p[2] == camera:
            views[p[1]] = max(views.get(p[1], 0), p[3] + 1)
    c, t = time.process_time(), time.perf_counter()
    rep = validate_submission(r, camera=camera, scenes=views)
    print(json.dumps({"members": rep.counts["checked_files"], "cpu_s": time.process_time() - c,
                      "wall_s": time.perf_counter() - t, "ok": rep.ok}))
"""


def _scenes(archive: Path, camera: str, n: int | None) -> dict[int, int]:
    from evaluator.submission import open_submission, parse_member

    views: dict[int, int] = {}
    with open_submission(archive) as r:
        for m in r.members():
            p = parse_member(m)
            if p and p[2] == camera:
                views[p[1]] = max(views.get(p[1], 0), p[3] + 1)
    keep = sorted(views)[:n] if n else sorted(views)
    return {s: views[s] for s in keep}


def _validator_in(tree: Path, archive: Path, camera: str, n: int) -> dict:
    out = subprocess.run([sys.executable, "-c", _TIME_VALIDATOR, str(archive), camera, str(n)], cwd=tree,
                         env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"}, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("archive", type=Path)
    p.add_argument("--camera", default="realsense")
    p.add_argument("--scenes", type=int, default=0, help="validate only the first N scenes (default all)")
    p.add_argument("--load-scenes", type=int, default=4, help="scenes whose rows are loaded both ways (default 4)")
    p.add_argument("--baseline-tree", type=Path, default=None)
    args = p.parse_args(argv)

    from evaluator.submission import open_submission, view_member
    from evaluator.validate import validate_submission
    from worker import view_store

    scenes = _scenes(args.archive, args.camera, args.scenes or None)
    out: dict = {"archive_mb": round(args.archive.stat().st_size / 1e6, 1), "scenes": len(scenes)}
    if args.baseline_tree is not None:
        base = _validator_in(args.baseline_tree, args.archive, args.camera, len(scenes))
        out["baseline_validate_ms_per_member"] = round(base["cpu_s"] / base["members"] * 1e3, 4)
        print(f"baseline validator ({args.baseline_tree}): {base['members']} members, cpu {base['cpu_s']:.2f} s, "
              f"wall {base['wall_s']:.2f} s -> {out['baseline_validate_ms_per_member']:.3f} ms/member", flush=True)
    new = _validator_in(REPO_ROOT, args.archive, args.camera, len(scenes))
    out["validate_ms_per_member"] = round(new["cpu_s"] / new["members"] * 1e3, 4)
    print(f"validator: {new['members']} members, cpu {new['cpu_s']:.2f} s, wall {new['wall_s']:.2f} s -> "
          f"{out['validate_ms_per_member']:.3f} ms/member", flush=True)

    with tempfile.TemporaryDirectory(prefix="sb-views-") as tmp:
        root = Path(tmp)
        writer = view_store.ViewStoreWriter(root, 1, 1, args.archive)
        c, t = time.process_time(), time.perf_counter()
        report = validate_submission(args.archive, camera=args.camera, scenes=scenes, on_rows=writer.add)
        folder = writer.commit() if report.ok else None
        cpu, wall = time.process_time() - c, time.perf_counter() - t
        members = report.counts.get("checked_files", 0)
        out["validate_and_store_ms_per_member"] = round(cpu / max(members, 1) * 1e3, 4)
        out["store_mb"] = round(writer.bytes / 1e6, 1)
        print(f"validator + view store: cpu {cpu:.2f} s, wall {wall:.2f} s -> "
              f"{out['validate_and_store_ms_per_member']:.3f} ms/member; store {out['store_mb']} MB "
              f"({'written' if folder else 'NOT written: ' + str(writer.given_up or report.summary())})", flush=True)
        if folder is None:
            print(json.dumps(out))
            return 1
        load = sorted(scenes)[: args.load_scenes]
        n_views = sum(scenes[s] for s in load)
        from evaluator.protocol import split_of_scene

        c = time.process_time()
        with open_submission(args.archive) as reader:
            for s in load:
                for v in range(scenes[s]):
                    reader.load(view_member(s, args.camera, v, split_of_scene(s)))
        archive_ms = (time.process_time() - c) / n_views * 1e3
        c = time.process_time()
        for s in load:
            scene = view_store.open_scene(root, 1, 1, args.archive, s)
            assert scene is not None
            with scene:
                for v in range(scenes[s]):
                    scene.load(v)
        store_ms = (time.process_time() - c) / n_views * 1e3
        out.update({"load_views": n_views, "archive_load_ms_per_view": round(archive_ms, 4),
                    "store_load_ms_per_view": round(store_ms, 4)})
        print(f"scorer's rows, {n_views} views of {len(load)} scene(s): archive {archive_ms:.3f} ms/view, "
              f"view store {store_ms:.3f} ms/view (cpu)", flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
