"""``suctionboard pack``: packed and unpacked submissions score identically, and packing shrinks."""

from __future__ import annotations

import numpy as np

from evaluator.dataset import Dataset
from evaluator.scene import score_scene
from evaluator.submission import open_submission, view_member
from evaluator.validate import validate_submission
from suctionboard.cli import main
from suctionboard.pack import pack_view

from tests.golden import store

#: every other view kept in the repository's golden copy (16 views)
VIEWS = store.cases()[0].views[::4]
N_KEPT = len(store.cases()[0].views)


def test_pack_view_is_idempotent_and_keeps_dtype(golden_dir):
    sub = golden_dir / "tiny" / "submissions" / "clean"
    with open_submission(sub) as r:
        arr = r.load(view_member(100, "realsense", VIEWS[1]))
    once = pack_view(arr)
    assert once.dtype == arr.dtype and once.shape[1] == 7
    assert 0 < once.shape[0] < arr.shape[0]
    np.testing.assert_array_equal(pack_view(once), once)


def test_packed_submission_scores_identically(golden_dir, tmp_path, capsys):
    case = golden_dir / "tiny"
    out = tmp_path / "packed.zip"
    assert main(["pack", "--dump", str(case / "submissions" / "clean"), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert f"packed {N_KEPT} views" in printed
    raw_size = sum(p.stat().st_size for p in (case / "submissions" / "clean").rglob("*.npz"))
    assert out.stat().st_size < raw_size
    report = validate_submission(out, camera="realsense", scenes={100: 256})
    # the golden copy keeps a subset of the views: those must be the only findings
    assert [(f.code, f.count) for f in report.errors] == [("missing_views", 256 - N_KEPT)], report.format_text()

    ds = Dataset(case / "dataset")
    gt = ds.load_scene(100, "realsense")
    with open_submission(case / "submissions" / "clean") as a, open_submission(out) as b:
        ra = score_scene(gt, lambda v: a.load(view_member(100, "realsense", v)), views=VIEWS)
        rb = score_scene(gt, lambda v: b.load(view_member(100, "realsense", v)), views=VIEWS)
    np.testing.assert_array_equal(ra.res, rb.res)
    for da, db in zip(ra.views, rb.views):
        np.testing.assert_array_equal(da.rows, db.rows)
        np.testing.assert_array_equal(da.collision, db.collision)
