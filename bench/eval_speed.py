"""Speed of the fast evaluator vs the literal reference implementation, in the same run.

Prints ms/view (wall and CPU) for both, their ratio, and each one's peak RSS (each measured in its
own child process). Defaults to the first golden case; ``--root/--dump/--camera/--scene`` pick
another dataset. The literal reference is slow (seconds per view), so it scores a sample of views.

``--case dense``: a kinect-like dense scene (6 objects, dense clouds of 100k–300k points, 256 views,
a surface-noise submission of 1,024 rows per view), generated with the synth code on first use and
cached under ``--tmp``. The scene is scored as ``evaluate()`` and the worker score one
(:func:`evaluator.scene.score_scene`: views in batches, each batch's rim profiles in one kernel call
per object). Its figure is ms/view INCLUDING the per-scene setup (dataset open, scene load,
per-object indexes), measured three ways in the same run: with the on-disk index cache
(:mod:`evaluator.index_cache`, built beforehand, the build timed apart), without it (the previous
path: indexes built in memory per process) and on the numpy path; ``--profile`` prints a cProfile
of the cached run.

    python bench/eval_speed.py [--views 256] [--ref-views 6]
    python bench/eval_speed.py --case dense [--json] [--profile]
    python bench/eval_speed.py --case dense --baseline-tree /work/main [--rounds 3] [--json]

``--baseline-tree``: the cached dense run of this tree and of another checkout (its own .venv and
kernels), alternating, in the same session: the cost of a change as a ratio. Measured for the
explicit FMA rounding (PROTOCOL §4.5 step 2, no BLAS products: issue 25) against main, 3 rounds on
the 2-core machine (load ~1.3): 2.85 vs 2.64 ms/view median wall (×1.08; min 2.65 vs 2.58, ×1.03),
2.61 vs 2.53 ms/view CPU (×1.03); identical results.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import sys
import tempfile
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


#: ``--pin``: how the measured processes were isolated (set by main, inherited by measure's children)
_PIN: dict = {"on": False}


def isolate() -> str:
    """Pin this process to the machine's last CPU and, where permitted, run it under SCHED_FIFO
    (priority 50), so that other load on a shared machine hardly disturbs its figures (the other
    processes move to the other CPUs). Returns what was done."""
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        return f"cpu {cpu}, SCHED_FIFO 50"
    except (PermissionError, OSError):
        return f"cpu {cpu} (SCHED_FIFO not permitted)"


def _child(fn, pin: bool, args: tuple) -> None:
    if pin:
        isolate()
    fn(*args)


def measure(kind: str, *args, target=None) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(target or _run, _PIN["on"], (kind, *args, q)))
    p.start()
    out = q.get()
    p.join()
    return out


# --------------------------------------------------------------------------- dense case
#: the dense case: one kinect scene of 6 settled catalogue objects (scene id and seed chosen so
#: that all 6 stay on the table and each dense cloud has 100k–300k points)
DENSE_SCENE, DENSE_SEED, DENSE_VERSION = 100, 2, 1
DENSE_CAMERA = "kinect"


def dense_case(tmp: Path) -> tuple[Path, Path]:
    """(dataset, submission) of the dense case under ``tmp``, generated on first use (~1 min)."""
    import shutil

    base = tmp / f"dense-v{DENSE_VERSION}"
    data, dump = base / "dataset", base / "submission"
    if (base / "complete").is_file():
        return data, dump
    from evaluator.baselines.run import run_baseline
    from evaluator.synth.builder import generate
    from evaluator.synth.presets import Preset

    shutil.rmtree(base, ignore_errors=True)
    t0 = time.perf_counter()
    preset = Preset(name="dense", splits={"test_seen": [DENSE_SCENE]}, views=256, image_size=(1280, 720),
                    objects_per_scene=(6, 6), all_objects=False, cameras=(DENSE_CAMERA,))
    generate(data, preset, seed=DENSE_SEED, progress=False, eval_only=True)
    run_baseline("surface-noise", data, DENSE_CAMERA, [DENSE_SCENE], out=dump, progress=False)
    (base / "complete").write_text(f"{time.perf_counter() - t0:.1f} s\n")
    return data, dump


def _run_scene(kind: str, root: str, dump: str, camera: str, scene: int, views: list[int],
               profile: bool, q) -> None:
    """One scene scored from a fresh process: setup (dataset, scene, every per-object index) and
    every view, each view's rows read untimed. ``kind``: ``cached`` / ``nocache`` / ``numpy`` /
    ``build`` (only the cache build, from nothing)."""
    if kind == "numpy":
        os.environ["SUCTIONBOARD_NO_KERNELS"] = "1"
    import numpy as np

    from evaluator import kernels
    from evaluator.dataset import Dataset
    from evaluator.scene import score_scene
    from evaluator.submission import open_submission, view_member

    with open_submission(dump) as r:
        arrays = [r.load(view_member(scene, camera, v, "test_seen")) for v in views]
    prof = None
    if profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    w0, c0 = time.perf_counter(), time.process_time()
    ds = Dataset(root, index_cache=False if kind == "nocache" else None)
    gt = ds.load_scene(scene, camera)
    for o in gt.objects:  # what the first views would build lazily without the cache
        o.dense_index, o.model_clusters  # noqa: B018 -- the attribute access itself builds the cached index (what is timed)
        if kind == "numpy":
            o.dense_index.tree  # noqa: B018 -- the attribute access itself builds the cached index (what is timed)
    setup_wall, setup_cpu = time.perf_counter() - w0, time.process_time() - c0
    out = []
    if kind != "build":  # as evaluate() and the worker score a scene
        out = list(score_scene(gt, dict(zip(views, arrays)), views).res)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    top = None
    if prof is not None:
        import io
        import pstats

        prof.disable()
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(18)
        top = buf.getvalue()
    n = max(len(out), 1)
    q.put({"kind": kind, "compiled": kernels.active() is not None, "views": len(out),
           "setup_ms": 1000 * setup_wall, "setup_cpu_ms": 1000 * setup_cpu,
           "ms_wall": 1000 * wall / n, "ms_cpu": 1000 * cpu / n,
           "dense_points": [int(o.dense.shape[0]) for o in gt.objects],
           "cache_dir": str(ds.index_cache_dir), "profile": top,
           "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "res": np.stack(out).tolist() if out else []})


_BASELINE_CHILD = """
import json, os, sys
tree, args = sys.argv[1], json.loads(sys.argv[2])
sys.path.insert(0, tree)
os.chdir(tree)
import bench.eval_speed as E
class Q:
    def put(self, x):
        print(json.dumps({k: x[k] for k in ("ms_wall", "ms_cpu", "views", "compiled", "res")}))
E._run_scene("cached", *args, False, Q())
"""


def _tree_run(tree: Path, common: tuple, cache: Path) -> dict:
    """The cached dense run of another checkout, in its own interpreter (its .venv, its compiled
    kernels) and its own index cache folder."""
    import subprocess

    py = tree / ".venv" / "bin" / "python"
    env = dict(os.environ, SUCTIONBOARD_INDEX_CACHE=str(cache))
    out = subprocess.run([str(py if py.exists() else sys.executable), "-c", _BASELINE_CHILD, str(tree),
                          json.dumps(list(common))], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare_trees(a, common: tuple, tmp: Path) -> dict:
    """``--baseline-tree``: this tree's and the baseline's cached runs, alternating (A B A B …),
    each in a fresh process with a warm index cache of its own; min and median ms/view of each
    and their ratio (this tree / baseline)."""
    import numpy as np

    here, base = REPO, Path(a.baseline_tree).resolve()
    caches = {here: tmp / "index-cache-here", base: tmp / "index-cache-baseline"}
    for tree in (here, base):  # warm-up: builds each tree's index cache, untimed
        _tree_run(tree, common, caches[tree])
    runs = {here: [], base: []}
    for _ in range(a.rounds):
        for tree in (here, base):
            runs[tree].append(_tree_run(tree, common, caches[tree]))
    mine, theirs = runs[here], runs[base]
    same = bool(np.array_equal(np.array(mine[0]["res"]), np.array(theirs[0]["res"])))
    med = lambda rs, k: float(np.median([r[k] for r in rs]))  # noqa: E731 -- a named one-line key/helper reads better than a def here
    return {
        "baseline_tree": str(base), "rounds": a.rounds,
        "this_ms_per_view_min": min(r["ms_wall"] for r in mine), "this_ms_per_view_median": med(mine, "ms_wall"),
        "baseline_ms_per_view_min": min(r["ms_wall"] for r in theirs),
        "baseline_ms_per_view_median": med(theirs, "ms_wall"),
        "this_cpu_ms_per_view_median": med(mine, "ms_cpu"), "baseline_cpu_ms_per_view_median": med(theirs, "ms_cpu"),
        "ratio_median": med(mine, "ms_wall") / med(theirs, "ms_wall"),
        "ratio_min": min(r["ms_wall"] for r in mine) / min(r["ms_wall"] for r in theirs),
        "identical_results_to_baseline": same,
    }


def main_dense(a) -> int:
    """The dense case (see the module docstring)."""
    import shutil

    import numpy as np

    tmp = Path(a.tmp)
    data, dump = dense_case(tmp)
    cache = tmp / f"dense-v{DENSE_VERSION}" / "index-cache"
    os.environ["SUCTIONBOARD_INDEX_CACHE"] = str(cache)  # inherited by the spawned children
    shutil.rmtree(cache, ignore_errors=True)
    views = list(range(a.views))
    common = (str(data), str(dump), DENSE_CAMERA, DENSE_SCENE, views)
    if a.baseline_tree:
        report = compare_trees(a, common, tmp / f"dense-v{DENSE_VERSION}")
        if a.json:
            print(json.dumps(report))
            return 0
        print(f"dense scene, cached indexes, {a.rounds} alternating rounds (ms/view incl. setup, wall):")
        print(f"this tree          : min {report['this_ms_per_view_min']:.2f}, median {report['this_ms_per_view_median']:.2f}"
              f" ({report['this_cpu_ms_per_view_median']:.2f} CPU)")
        print(f"baseline {report['baseline_tree']}: min {report['baseline_ms_per_view_min']:.2f}, "
              f"median {report['baseline_ms_per_view_median']:.2f} ({report['baseline_cpu_ms_per_view_median']:.2f} CPU)")
        print(f"ratio this/baseline: {report['ratio_median']:.3f} (median), {report['ratio_min']:.3f} (min)")
        print(f"identical results to the baseline: {report['identical_results_to_baseline']}")
        return 0
    build = measure("build", *common, False, target=_run_scene)
    cached = measure("cached", *common, False, target=_run_scene)
    profiled = measure("cached", *common, True, target=_run_scene) if a.profile else None  # apart: cProfile slows it
    nocache = measure("nocache", *common, False, target=_run_scene)
    numpy_path = measure("numpy", *common, False, target=_run_scene) if cached["compiled"] else None
    identical = bool(np.array_equal(np.array(cached["res"]), np.array(nocache["res"])))
    if numpy_path:
        identical = identical and bool(np.array_equal(np.array(cached["res"]), np.array(numpy_path["res"])))
    ref = None
    if a.ref_views:
        step = max(len(views) // a.ref_views, 1)
        ref_views = views[::step][: a.ref_views + 1]
        ref = measure("reference", str(data), str(dump), DENSE_CAMERA, DENSE_SCENE, ref_views)
    report = {
        "case": "dense", "views": cached["views"], "dense_points": cached["dense_points"],
        "ms_per_view_incl_setup": cached["ms_wall"], "cpu_ms_per_view_incl_setup": cached["ms_cpu"],
        "setup_ms": cached["setup_ms"], "peak_rss_mib": cached["peak_rss_mib"],
        "cache_build_ms": build["setup_ms"],
        "nocache_ms_per_view_incl_setup": nocache["ms_wall"], "nocache_cpu_ms_per_view_incl_setup": nocache["ms_cpu"],
        "nocache_setup_ms": nocache["setup_ms"], "speedup_vs_nocache_cpu": nocache["ms_cpu"] / cached["ms_cpu"],
        "nocache_peak_rss_mib": nocache["peak_rss_mib"],
        "speedup_vs_nocache": nocache["ms_wall"] / cached["ms_wall"],
        "numpy_ms_per_view_incl_setup": numpy_path["ms_wall"] if numpy_path else None,
        "speedup_vs_numpy": numpy_path["ms_wall"] / cached["ms_wall"] if numpy_path else None,
        "reference_ms_per_view": ref["ms_wall"] if ref else None,
        "speedup_vs_reference": ref["ms_wall"] / cached["ms_wall"] if ref else None,
        "identical_results": identical, "compiled_kernels": cached["compiled"], "blas_threads": a.threads,
        "pinned": a.pin,
    }
    if profiled is not None:
        print(profiled["profile"], file=sys.stderr)
    if a.json:
        print(json.dumps(report))
        return 0
    print(f"dense scene        : {len(views)} views, dense clouds {cached['dense_points']} points"
          + ("; each measured process pinned (--pin)" if a.pin else ""))
    print(f"cached indexes     : {cached['ms_wall']:8.2f} ms/view incl. setup ({cached['ms_cpu']:.2f} CPU); "
          f"setup {cached['setup_ms']:.1f} ms; peak RSS {cached['peak_rss_mib']:.0f} MiB "
          f"(cache built once in {build['setup_ms']:.0f} ms)")
    print(f"no cache (before)  : {nocache['ms_wall']:8.2f} ms/view incl. setup ({nocache['ms_cpu']:.2f} CPU); "
          f"setup {nocache['setup_ms']:.1f} ms; "
          f"peak RSS {nocache['peak_rss_mib']:.0f} MiB  -> {report['speedup_vs_nocache']:.2f}x")
    if numpy_path:
        print(f"numpy path         : {numpy_path['ms_wall']:8.2f} ms/view incl. setup -> "
              f"{report['speedup_vs_numpy']:.1f}x")
    if ref:
        print(f"literal reference  : {ref['ms_wall']:8.1f} ms/view over {ref['views']} views -> "
              f"{report['speedup_vs_reference']:.0f}x")
    print(f"identical results (cached / no cache / numpy): {identical}")
    return 0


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
    ap.add_argument("--case", choices=("golden", "dense"), default="golden",
                    help="golden (default: the repository's tiny case, or --root/--dump) or dense")
    ap.add_argument("--tmp", default=str(Path(tempfile.gettempdir()) / "suctionboard-bench"),
                    help="where the dense case is generated and cached")
    ap.add_argument("--profile", action="store_true", help="dense case: cProfile of the cached run (stderr)")
    ap.add_argument("--baseline-tree", default=None,
                    help="dense case: also time the cached run of another checkout (e.g. /work/main, with its "
                         "own .venv), alternating with this tree's --rounds times, and print the ratio")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds for --baseline-tree")
    ap.add_argument("--pin", action="store_true",
                    help="run each measured process alone on the last CPU under SCHED_FIFO where permitted "
                         "(steadier figures on a busy machine)")
    a = ap.parse_args()
    _PIN["on"] = a.pin
    # set before the measured (spawned) processes import numpy: the literal reference's big matrix
    # products would otherwise use several BLAS threads and inflate its CPU time
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(a.threads)
    if a.case == "dense":
        return main_dense(a)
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
