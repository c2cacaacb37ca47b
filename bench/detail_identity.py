"""Bit-identity check of the per-view details before/after a change to the scoring pipeline.

``dump`` scores scenes of a dataset with a submission and pickles every view's details (``res``,
kept ``rows``, ``obj_index``, ``seal``, ``wrench``, ``collision``, ``precision``, survivor and
re-check counts); ``compare`` checks two dumps bit for bit (floats compared by their bytes, so
signed zeros and NaN payloads count) and exits 1 on any difference. Run ``dump`` once from the
old tree (``PYTHONPATH=<old checkout>``) and once from the new one, then ``compare``.

    python bench/detail_identity.py dump --root /work/var/full \\
        --dump /tmp/suctionboard-bench/sub-full-surface-noise-realsense.zip --camera realsense \\
        --scenes 100 130 160 --out /tmp/after.pkl [--numpy] [--views 48]
    python bench/detail_identity.py compare /tmp/before.pkl /tmp/after.pkl
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path and not os.environ.get("PYTHONPATH"):
    sys.path.insert(0, str(REPO))

FIELDS = ("view", "n_rows", "rows", "obj_index", "seal", "wrench", "collision", "precision", "n_survivors",
          "rechecked")


def dump(a: argparse.Namespace) -> int:
    if a.numpy:  # the documented switch to the numpy path, before the evaluator is imported
        os.environ["SUCTIONBOARD_NO_KERNELS"] = "1"
    from evaluator.dataset import Dataset
    from evaluator.evaluate import score_submission_scene
    from evaluator.submission import open_submission

    ds = Dataset(a.root, index_cache=a.index_cache) if a.index_cache else Dataset(a.root)
    out, t0 = {}, time.perf_counter()
    with open_submission(a.dump) as reader:
        for s in a.scenes:
            views = range(a.views) if a.views else None
            r = score_submission_scene(ds, reader, s, a.camera, views=views)
            out[(a.camera, s)] = {"res": r.res, "views": [{f: getattr(d, f) for f in FIELDS} for d in r.views]}
    with open(a.out, "wb") as fh:
        pickle.dump(out, fh)
    n = sum(len(v["views"]) for v in out.values())
    print(f"{n} views in {time.perf_counter() - t0:.1f} s -> {a.out}")
    return 0


def _same(x, y) -> bool:
    import numpy as np

    if not isinstance(x, np.ndarray):
        return x == y
    if x.dtype != y.dtype or x.shape != y.shape:
        return False
    return bool(np.array_equal(np.ascontiguousarray(x).view(np.uint8), np.ascontiguousarray(y).view(np.uint8)))


def compare(a: argparse.Namespace) -> int:
    with open(a.before, "rb") as fh:
        before = pickle.load(fh)
    with open(a.after, "rb") as fh:
        after = pickle.load(fh)
    if before.keys() != after.keys():
        print(f"different scenes: {sorted(before)} vs {sorted(after)}")
        return 1
    n = bad = 0
    for key in before:
        A, B = before[key], after[key]
        if len(A["views"]) != len(B["views"]) or not _same(A["res"], B["res"]):
            bad += 1
            print(f"{key}: res differs")
        for va, vb in zip(A["views"], B["views"]):
            n += 1
            for f in FIELDS:
                if not _same(va[f], vb[f]):
                    bad += 1
                    print(f"{key} view {va['view']}: {f} differs")
    print(f"{n} views compared, {bad} differences")
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump", help="score scenes and pickle every view's details")
    d.add_argument("--root", required=True)
    d.add_argument("--dump", required=True, help="submission (zip or folder)")
    d.add_argument("--camera", default="realsense")
    d.add_argument("--scenes", type=int, nargs="+", required=True)
    d.add_argument("--views", type=int, default=0, help="only the first N views of each scene (0: all)")
    d.add_argument("--index-cache", help="index cache folder (default: the dataset's)")
    d.add_argument("--numpy", action="store_true", help="the numpy path (no compiled kernels)")
    d.add_argument("--out", required=True)
    c = sub.add_parser("compare", help="compare two dumps bit for bit")
    c.add_argument("before")
    c.add_argument("after")
    a = ap.parse_args()
    return dump(a) if a.cmd == "dump" else compare(a)


if __name__ == "__main__":
    raise SystemExit(main())
