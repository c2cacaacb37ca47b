"""The per-run view store: written by the validator, read by the scorer with bit-identical results,
ignored whenever it is not a complete store of this run and archive, removed at the run's end, and
swept when orphaned; written with bounded memory."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evaluator import protocol as P
from server.db import session_scope
from server.models import Submission
from server.states import start_rerun, transition
from tests.evaluator import helpers as H
from tests.fixtures.services import REPO_ROOT
from tests.worker import helpers
from tests.worker.checks import assert_finished_like_reference
from worker import pipeline, view_store
from worker.sweeper import sweep_view_stores


def _archive(tmp_path: Path, size: int = 1000) -> Path:
    path = tmp_path / "sub.zip"
    path.write_bytes(b"z" * size)
    return path


def _odd_views() -> dict[int, np.ndarray]:
    """Views in every accepted float type and layout, extra columns, an empty view."""
    base = [H.valid_rows(9, seed=v) for v in range(6)]
    extra = np.column_stack([base[4], np.arange(9.0), np.arange(9.0)])
    return {0: base[0].astype("<f4"), 1: base[1].astype("<f2"), 2: base[2].astype(">f8"),
            3: np.asfortranarray(base[3].astype("<f4")), 4: extra, 5: np.zeros((0, 9), dtype="<f4")}


def test_round_trip_gives_the_scorers_float64_values(tmp_path: Path) -> None:
    root, archive = tmp_path / "views", _archive(tmp_path, 10**6)
    views = _odd_views()
    w = view_store.ViewStoreWriter(root, 7, 2, archive)
    for v, arr in views.items():
        w.add(100, v, arr)
    w.add(130, 0, views[0])
    assert w.commit() == view_store.run_dir(root, 7, 2)
    assert not list((root / "00000007").glob(".tmp-*"))
    scene = view_store.open_scene(root, 7, 2, archive, 100)
    assert scene is not None
    with scene:
        for v, arr in views.items():
            got = scene.load(v)
            want = arr[:, : P.MIN_COLUMNS].astype(np.float64)  # what score_view computes
            assert got.shape == want.shape
            assert np.array_equal(got.astype(np.float64), want)
            assert got.dtype.itemsize == arr.dtype.itemsize  # the submitted precision, not widened
    assert view_store.open_scene(root, 7, 2, archive, 131) is None  # a scene it does not hold
    assert view_store.open_scene(root, 7, 2, archive, 130) is not None


def test_incomplete_stale_or_foreign_stores_are_ignored(tmp_path: Path) -> None:
    root, archive = tmp_path / "views", _archive(tmp_path)
    rows = H.valid_rows(5)
    # a writer that never committed (killed): only a temporary folder
    w = view_store.ViewStoreWriter(root, 1, 1, archive)
    w.add(100, 0, rows)
    assert view_store.open_scene(root, 1, 1, archive, 100) is None
    w.commit()
    assert view_store.open_scene(root, 1, 1, archive, 100) is not None
    assert view_store.open_scene(root, 1, 2, archive, 100) is None  # another run
    assert view_store.open_scene(root, 2, 1, archive, 100) is None  # another submission
    folder = view_store.run_dir(root, 1, 1)
    # a store copied under another run's name names its own run in its manifest
    shutil.copytree(folder, view_store.run_dir(root, 1, 3))
    assert view_store.open_scene(root, 1, 3, archive, 100) is None
    # truncated rows file
    data = (folder / "scene_0100.rows").read_bytes()
    (folder / "scene_0100.rows").write_bytes(data[:-4])
    assert view_store.open_scene(root, 1, 1, archive, 100) is None
    # same size, different bytes: the view's checksum refuses it when read
    (folder / "scene_0100.rows").write_bytes(bytes([data[0] ^ 1]) + data[1:])
    scene = view_store.open_scene(root, 1, 1, archive, 100)
    assert scene is not None
    with scene, pytest.raises(view_store.StoreCorrupt):
        scene.load(0)
    (folder / "scene_0100.rows").write_bytes(data)
    # the archive changed (a new mtime) since the store was written
    st = archive.stat()
    os.utime(archive, ns=(st.st_atime_ns, st.st_mtime_ns + 1000))
    assert view_store.open_scene(root, 1, 1, archive, 100) is None
    os.utime(archive, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert view_store.open_scene(root, 1, 1, archive, 100) is not None
    (folder / view_store.MANIFEST).unlink()
    assert view_store.open_scene(root, 1, 1, archive, 100) is None


def test_a_store_larger_than_the_archive_is_given_up(tmp_path: Path) -> None:
    root, archive = tmp_path / "views", _archive(tmp_path, 500)
    w = view_store.ViewStoreWriter(root, 1, 1, archive)
    w.add(100, 0, H.valid_rows(8).astype("<f4"))  # 224 bytes
    w.add(100, 1, H.valid_rows(8).astype("<f4"))  # 448
    w.add(100, 2, H.valid_rows(8).astype("<f4"))  # 672 > 500
    assert w.given_up and w.commit() is None
    assert not view_store.submission_dir(root, 1).exists() or not any(view_store.submission_dir(root, 1).iterdir())


_KILLED_WRITER = """
import os, signal, sys
import numpy as np
from pathlib import Path
from worker import view_store
from tests.evaluator import helpers as H
w = view_store.ViewStoreWriter(Path(sys.argv[1]), 5, 1, Path(sys.argv[2]))
for v in range(3):
    w.add(100, v, H.valid_rows(50, seed=v))
w.add(130, 0, H.valid_rows(50))
w._close_scene()
(w.tmp / view_store.MANIFEST).write_text("{")  # even mid-way through the manifest
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_writer_killed_mid_write_leaves_nothing_trusted_and_the_sweep_removes_it(tmp_path: Path) -> None:
    root, archive = tmp_path / "views", _archive(tmp_path, 10**6)
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(root), str(archive)], cwd=REPO_ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    left = list(view_store.submission_dir(root, 5).iterdir())
    assert [p.name.startswith(".tmp-run-1-") for p in left] == [True]
    assert view_store.open_scene(root, 5, 1, archive, 100) is None
    # the run is still live: the sweep keeps it (a retry will rebuild); once it is not, removed
    assert view_store.sweep(root, lambda ids: {5: 1}, now=time.time() + 300) == []
    assert view_store.sweep(root, lambda ids: {}, now=time.time() + 300) == left
    assert not root.joinpath("00000005").exists()


def test_sweep_removes_orphans_only(tmp_path: Path) -> None:
    root, archive = tmp_path / "views", _archive(tmp_path, 10**6)
    for sid, run in ((1, 1), (1, 2), (2, 1), (3, 4)):
        w = view_store.ViewStoreWriter(root, sid, run, archive)
        w.add(100, 0, H.valid_rows(5))
        w.commit()
    (root / "stray.txt").write_text("x")
    now = time.time()
    live = {1: 2, 3: 4}  # 1 is at run 2 (run 1 superseded), 2 is terminal or gone, 3 is live
    assert view_store.sweep(root, lambda ids: live, now=now) == []  # all younger than the grace
    removed = view_store.sweep(root, lambda ids: live, now=now + view_store.SWEEP_GRACE_S + 1)
    assert sorted(p.relative_to(root).as_posix() for p in removed) == ["00000001/run-1", "00000002/run-1", "stray.txt"]
    assert view_store.open_scene(root, 1, 2, archive, 100) is not None
    assert view_store.open_scene(root, 3, 4, archive, 100) is not None
    removed = view_store.sweep(root, lambda ids: live, now=now + view_store.ORPHAN_AGE_S + 1)  # a day old
    assert sorted(p.relative_to(root).as_posix() for p in removed) == ["00000001/run-2", "00000003/run-4"]
    assert list(root.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# through the pipeline (in-process steps over a real database)
# ---------------------------------------------------------------------------------------------

@pytest.fixture
def svc(service_factory, sqlite_url: str):  # type: ignore[no-untyped-def]
    return service_factory(sqlite_url, "memory://")


def _store_root(settings: Any) -> Path:
    return view_store.store_root(settings.archives_dir)


def _job(settings: Any, sid: int) -> pipeline.Job:
    with session_scope(settings) as s:
        return pipeline._job(settings, s, s.get(Submission, sid))


def test_scoring_from_the_store_is_bit_identical_and_needs_no_archive_read(svc, tiny_zip: Path, tmp_path: Path,
                                                                          reference) -> None:  # type: ignore[no-untyped-def]
    archive = tmp_path / "copy.zip"
    shutil.copyfile(tiny_zip, archive)
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, archive)
    plan = pipeline.prepare(svc.settings, sid, 1)
    assert view_store.run_dir(_store_root(svc.settings), sid, 1).joinpath(view_store.MANIFEST).is_file()
    with session_scope(svc.settings) as s:  # as score() does before it scores the first scene
        transition(s, s.get(Submission, sid), "running")
    job = _job(svc.settings, sid)
    off = svc.settings.model_copy(update={"view_store_enabled": False})
    from_archive = {scene: pipeline._score_scene(off, job, scene) for scene in plan.scenes}
    # the archive's bytes replaced (same size and mtime: the store still matches it), so only a
    # scorer reading the store can still produce the reference numbers
    st = archive.stat()
    archive.write_bytes(b"\0" * st.st_size)
    os.utime(archive, ns=(st.st_atime_ns, st.st_mtime_ns))
    with pytest.raises(pipeline.PermanentFailure):
        pipeline._score_scene(off, job, plan.scenes[0])
    for scene in plan.scenes:
        res, metrics, breakdown = pipeline._score_scene(svc.settings, job, scene)
        a_res, a_metrics, a_breakdown = from_archive[scene]
        assert res.dtype == a_res.dtype and res.tobytes() == a_res.tobytes()
        assert metrics == a_metrics and breakdown == a_breakdown
    for scene in plan.scenes:
        pipeline.score(svc.settings, sid, 1, scene)
    assert pipeline.finish(svc.settings, sid, 1)
    assert_finished_like_reference(svc.settings, sid, reference)
    assert not view_store.submission_dir(_store_root(svc.settings), sid).exists()  # removed at `finished`


def test_no_store_for_a_failed_validation_nor_after_fail_cancel_or_rerun(svc, tiny_zip: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    root = _store_root(svc.settings)
    # a submission that fails validation (one view's directions scaled) leaves no store
    bad_dir = tmp_path / "bad"
    shutil.copytree(helpers_tiny_root(tiny_zip, tmp_path), bad_dir)
    member = next(bad_dir.rglob("*.npz"))
    arr = np.load(member)["arr_0"].copy()
    arr[:, 1:4] *= 3.0
    with open(member, "wb") as fh:
        np.savez(fh, arr)
    bad = helpers.zip_dir(bad_dir, tmp_path / "bad.zip")
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, bad)
    with pytest.raises(pipeline.SubmissionFailed):
        pipeline.prepare(svc.settings, sid, 1)
    assert not any(view_store.submission_dir(root, sid).glob("*"))

    # a valid one: store at validation, gone when the run fails
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    pipeline.prepare(svc.settings, sid, 1)
    assert view_store.run_dir(root, sid, 1).is_dir()
    assert pipeline.fail(svc.settings, sid, 1, "test")
    assert not view_store.run_dir(root, sid, 1).exists()
    # a new run rebuilds its own store and removes the old run's
    with session_scope(svc.settings) as s:
        start_rerun(s, s.get(Submission, sid))
    stale = view_store.run_dir(root, sid, 1)
    stale.mkdir(parents=True)
    pipeline.prepare(svc.settings, sid, 2)
    assert not stale.exists() and view_store.run_dir(root, sid, 2).is_dir()
    # cancelled: the scorer that notices drops the store; else the sweep does
    with session_scope(svc.settings) as s:
        transition(s, s.get(Submission, sid), "cancelled", "by owner")
    job = _job(svc.settings, sid)
    with pytest.raises(pipeline.Stop):
        pipeline._score_scene(svc.settings, job, job.scene_ids[0])
    assert not view_store.run_dir(root, sid, 2).exists()
    # the sweeper's database query: stores of terminal runs are orphans, live ones are kept
    sid2 = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    pipeline.prepare(svc.settings, sid2, 1)
    with session_scope(svc.settings) as s:
        transition(s, s.get(Submission, sid2), "cancelled", "by owner")
    sid3 = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    pipeline.prepare(svc.settings, sid3, 1)
    old = time.time() - view_store.SWEEP_GRACE_S - 5
    for p in root.rglob("*"):
        os.utime(p, (old, old))
    assert sweep_view_stores(svc.settings) == 1
    assert not view_store.submission_dir(root, sid2).exists()
    assert view_store.run_dir(root, sid3, 1).is_dir()


def helpers_tiny_root(tiny_zip: Path, tmp_path: Path) -> Path:
    """The tiny submission as a folder (unzipped copy)."""
    import zipfile

    out = tmp_path / "tiny-unzipped"
    with zipfile.ZipFile(tiny_zip) as zf:
        zf.extractall(out)
    return out


def test_the_store_can_be_turned_off(service_factory, sqlite_url: str, tiny_zip: Path, reference) -> None:  # type: ignore[no-untyped-def]
    svc = service_factory(sqlite_url, "memory://", view_store_enabled=False)
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    plan = pipeline.prepare(svc.settings, sid, 1)
    assert not _store_root(svc.settings).exists()
    for scene in plan.scenes:
        pipeline.score(svc.settings, sid, 1, scene)
    assert pipeline.finish(svc.settings, sid, 1)
    assert_finished_like_reference(svc.settings, sid, reference)


# ---------------------------------------------------------------------------------------------
# memory
# ---------------------------------------------------------------------------------------------

_PEAK = """
import sys, zipfile
from pathlib import Path
import numpy as np
from evaluator.validate import validate_submission
from evaluator.submission import view_member
from tests.evaluator import helpers as H
from worker import view_store

tmp = Path(sys.argv[1])
views, rows = 256, 4096
zpath = tmp / "big.zip"
with zipfile.ZipFile(zpath, "w", zipfile.ZIP_STORED) as zf:
    base = H.valid_rows(rows, seed=0)  # float64: 4096 x 7 x 8 B = 224 KiB per view, 56 MiB per scene
    for v in range(views):
        arr = base.copy()
        arr[:, 0] += v  # distinct files
        import io
        buf = io.BytesIO()
        np.savez(buf, arr)
        zf.writestr(view_member(100, "realsense", v), buf.getvalue())
del base, arr, buf

def kib(field):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])

Path("/proc/self/clear_refs").write_text("5")
before = kib("VmRSS")
w = view_store.ViewStoreWriter(tmp / "views", 1, 1, zpath)
report = validate_submission(zpath, camera="realsense", scenes={100: views}, on_rows=w.add)
assert report.ok, report.format_text()
assert w.commit() is not None
print(kib("VmHWM") - before, w.bytes)
"""


def test_validating_and_storing_a_scene_keeps_peak_memory_bounded(tmp_path: Path) -> None:
    """A 56 MiB scene (256 views x 4096 rows, float64) validated and stored: the peak RSS grows by
    a few views' worth, never by the scene (the writer streams view by view)."""
    proc = subprocess.run([sys.executable, "-c", _PEAK, str(tmp_path)], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    growth_kib, stored = (int(x) for x in proc.stdout.split())
    assert stored == 256 * 4096 * 7 * 8  # the whole scene went to the store ...
    assert growth_kib < 16 * 1024, f"peak RSS grew {growth_kib} KiB"  # ... never more than ~16 MiB in memory


def test_remove_takes_the_run_folder_out_of_the_way_first(tmp_path: Path) -> None:
    root, archive = tmp_path / "views", _archive(tmp_path, 10**6)
    for run in (1, 2):
        w = view_store.ViewStoreWriter(root, 4, run, archive)
        w.add(100, 0, H.valid_rows(5))
        w.commit()
    view_store.remove(root, 4, 1)
    assert sorted(p.name for p in view_store.submission_dir(root, 4).iterdir()) == ["run-2"]  # no trash left
    view_store.remove(root, 4, 2)
    assert not view_store.submission_dir(root, 4).exists()
    view_store.remove(root, 4, 3)  # nothing there: no error
