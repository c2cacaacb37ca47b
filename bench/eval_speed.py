"""Speed of the fast evaluator vs the literal reference implementation, in the same run.

Prints ms/view (wall and CPU) for both, their ratio, and each one's peak RSS (each measured in its
own child process). Defaults to the first golden case; ``--root/--dump/--camera/--scene`` pick
another dataset. The literal reference is slow (seconds per view), so it scores a sample of views.

    python bench/eval_speed.py [--views 256] [--ref-views 6]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

OFFICIAL_S_PER_VIEW = (0.27, 0.29)  # tests/golden/README.md, official code on this machine class


def _run(kind: str, root: str, dump: str, camera: str, scene: int, views: list[int], q) -> None:
    if kind == "numpy":  # the fast evaluator without its compiled kernels (the documented switch)
        os.environ["SUCTIONBOARD_NO_KERNELS"] = "1"
    import numpy as np

    from evaluator import kernels
    from evaluator.dataset import Dataset
    from evaluator.reference import reference_view
    from evaluator.scene import score_view
    from evaluator.submission import open_submission, view_member

    fn = reference_view if kind == "reference" else score_view
    ds = Dataset(root)
    gt = ds.load_scene(scene, camera)
    split = ds.manifest.split_of(scene)
    out = []
    wall = cpu = 0.0
    with open_submission(dump) as r:
        # warm-up on the first view (builds the per-object caches, as any real run does once per object)
        arr = r.load(view_member(scene, camera, views[0], split))
        t_first = time.perf_counter()
        fn(arr, gt, views[0])
        t_first = time.perf_counter() - t_first
        rest = views[1:] or views
        for v in rest:  # each view is read untimed, then scored: only the scoring is measured
            arr = r.load(view_member(scene, camera, v, split))
            w0, c0 = time.perf_counter(), time.process_time()
            d = fn(arr, gt, v)
            wall, cpu = wall + time.perf_counter() - w0, cpu + time.process_time() - c0
            out.append(d["precision"] if kind == "reference" else d.precision)
    q.put({"kind": kind, "compiled": kernels.active() is not None, "views": len(rest),
           "ms_wall": 1000 * wall / len(rest), "ms_cpu": 1000 * cpu / len(rest),
           "first_view_ms": 1000 * t_first, "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "res": np.stack(out).tolist()})


def measure(kind: str, *args) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_run, args=(kind, *args, q))
    p.start()
    out = q.get()
    p.join()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", help="dataset (default: the repository's golden tiny case)")
    ap.add_argument("--dump", help="submission (default: the golden tiny/clean submission)")
    ap.add_argument("--camera", default="realsense")
    ap.add_argument("--scene", type=int, default=100)
    ap.add_argument("--views", type=int, default=256,
                    help="views scored by the fast evaluator (at most the views the submission holds)")
    ap.add_argument("--ref-views", type=int, default=6, help="views scored by the literal reference")
    ap.add_argument("--threads", type=int, default=1,
                    help="BLAS threads in each measured process (default 1: a single-core comparison)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    # set before the measured (spawned) processes import numpy: the literal reference's big matrix
    # products would otherwise use several BLAS threads and inflate its CPU time
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(a.threads)
    if a.root is None or a.dump is None:  # the repository's golden copy (a subset of the 256 views)
        from tests.golden import store

        golden = store.extract(store.default_cache())
        case = next(c for c in store.cases() if c.case == "tiny" and c.name == "clean")
        a.root = a.root or str(golden / case.case / "dataset")
        a.dump = a.dump or str(golden / case.submission)
        views = list(case.views)[: a.views]
    else:
        views = list(range(a.views))
    common = (a.root, a.dump, a.camera, a.scene)
    fast = measure("fast", *common, views)
    numpy_path = measure("numpy", *common, views) if fast["compiled"] else None
    step = max(len(views) // a.ref_views, 1)
    ref_views = views[::step][: a.ref_views + 1]
    ref = measure("reference", *common, ref_views)
    # same numbers on the views both scored
    import numpy as np

    fast_res = np.array(fast["res"])
    idx = [views.index(v) - 1 for v in ref_views[1:]]
    agree = bool(np.allclose(fast_res[idx], np.array(ref["res"])[: len(idx)], atol=1e-12, rtol=0)) if idx else None
    ratio = ref["ms_wall"] / fast["ms_wall"]
    report = {
        "fast_ms_per_view_wall": fast["ms_wall"], "fast_ms_per_view_cpu": fast["ms_cpu"],
        "fast_views_per_s": 1000 / fast["ms_wall"], "fast_first_view_ms": fast["first_view_ms"],
        "fast_peak_rss_mib": fast["peak_rss_mib"],
        "reference_ms_per_view_wall": ref["ms_wall"], "reference_ms_per_view_cpu": ref["ms_cpu"],
        "reference_peak_rss_mib": ref["peak_rss_mib"],
        "speedup_vs_reference": ratio, "blas_threads": a.threads,
        "speedup_vs_official_published": 1000 * sum(OFFICIAL_S_PER_VIEW) / 2 / fast["ms_wall"],
        "results_agree": agree, "compiled_kernels": fast["compiled"],
        "numpy_path_ms_per_view_wall": numpy_path["ms_wall"] if numpy_path else None,
        "numpy_path_peak_rss_mib": numpy_path["peak_rss_mib"] if numpy_path else None,
    }
    if a.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"fast evaluator     : {fast['ms_wall']:8.2f} ms/view wall, {fast['ms_cpu']:8.2f} ms/view CPU "
          f"({1000 / fast['ms_wall']:.1f} views/s) over {fast['views']} views; first view {fast['first_view_ms']:.0f} ms "
          f"(builds per-object caches); peak RSS {fast['peak_rss_mib']:.0f} MiB")
    if not fast["compiled"]:
        print("                     (compiled kernels NOT built: this is the numpy path; see evaluator/kernels.py)")
    if numpy_path:
        print(f"  numpy path only  : {numpy_path['ms_wall']:8.2f} ms/view wall (fallback without the compiled kernels, "
              f"{numpy_path['ms_wall'] / fast['ms_wall']:.1f}x slower); "
              f"peak RSS {numpy_path['peak_rss_mib']:.0f} MiB")
    print(f"literal reference  : {ref['ms_wall']:8.1f} ms/view wall, {ref['ms_cpu']:8.1f} ms/view CPU over "
          f"{ref['views']} views; peak RSS {ref['peak_rss_mib']:.0f} MiB")
    print(f"speed-up           : {ratio:.0f}x vs the literal reference measured in this run "
          f"(wall time, {a.threads} BLAS thread(s) each)")
    print(f"vs official code   : {report['speedup_vs_official_published']:.0f}x (official 0.27-0.29 s/view, "
          "figure from tests/golden/README.md, not measured here)")
    print(f"results agree on the views both scored: {agree}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
