"""The on-disk index cache (evaluator/index_cache.py): same scores with and without it, on both
paths; corrupt, stale and half-written entries are rebuilt; racing builders; where it lives."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from evaluator import index_cache, kernels
from evaluator.dataset import Dataset, cached_object, load_object
from evaluator.evaluate import score_submission_scene
from evaluator.submission import open_submission
from tests.golden import store

pytestmark = pytest.mark.slow  # bin/run-tests --fast leaves it out: it builds and rebuilds the scene index caches

CASE = next(c for c in store.cases() if c.case == "tiny" and c.name == "clean")
SCENE, CAMERA = 100, "realsense"


@pytest.fixture()
def dataset(golden_dir, tmp_path) -> Path:
    """A private copy of the golden tiny dataset (its files may be edited by the test)."""
    dst = tmp_path / "dataset"
    shutil.copytree(golden_dir / CASE.case / "dataset", dst, ignore=shutil.ignore_patterns(index_cache.DIR_NAME))
    return dst


def _obj_ids(root: Path) -> list[int]:
    return sorted(int(p.stem) for p in (root / "dense_point_clouds").glob("*.npz"))


def _entries(cache: Path, kind: str = "object") -> list[Path]:
    return sorted(p for p in cache.iterdir() if p.name.startswith(kind + "-"))


def _assert_same_object(a, b) -> None:
    ia, ib = a.dense_index, b.dense_index
    for name in ("xyz", "starts", "counts", "cell_ids", "centres", "offsets", "lo", "dims"):
        assert np.array_equal(getattr(ia, name), getattr(ib, name)), name
    assert (ia.cell, ia.radius) == (ib.cell, ib.radius)
    assert np.array_equal(ia.center, ib.center)
    assert np.array_equal(a.model, b.model) and np.array_equal(a.stored, b.stored)
    assert a.stored.dtype == b.stored.dtype
    assert np.array_equal(a.dense_mean, b.dense_mean) and a.dense_radius == b.dense_radius
    for x, y in zip(a.model_clusters, b.model_clusters):
        assert np.array_equal(x, y)


@pytest.mark.parametrize("path", ["compiled", "numpy"] if kernels.active() is not None else ["numpy"])
def test_scores_identical_with_and_without_cache(dataset, golden_dir, tmp_path, path):
    sub = golden_dir / CASE.submission
    views = list(CASE.views)[:12]
    mode = kernels.disabled() if path == "numpy" else _null()
    res = {}
    with mode:
        for label, setting in (("off", False), ("build", tmp_path / "c"), ("mapped", tmp_path / "c")):
            ds = Dataset(dataset, index_cache=setting)
            with open_submission(sub) as r:
                res[label] = score_submission_scene(ds, r, SCENE, CAMERA, views=views).res
    assert (tmp_path / "c").is_dir() and _entries(tmp_path / "c") and _entries(tmp_path / "c", "scene")
    assert np.array_equal(res["off"], res["build"]) and np.array_equal(res["off"], res["mapped"])
    assert res["off"].any()  # the case scores something, so equality is not vacuous


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def test_mapped_object_equals_built_one_and_is_read_only(dataset, tmp_path):
    oid = _obj_ids(dataset)[0]
    cached_object(dataset, oid, tmp_path)  # builds
    mapped = cached_object(dataset, oid, tmp_path)  # maps
    fresh = load_object(dataset, oid)
    _assert_same_object(mapped, fresh)
    xyz = mapped.dense_index.xyz
    assert not xyz.flags.writeable and not xyz.flags.owndata  # a view of the read-only mapping
    with pytest.raises(ValueError):
        mapped.stored[0, 0] = 1.0


@pytest.mark.parametrize("damage", ["truncate", "meta", "shape", "empty-dir"])
def test_corrupt_entry_is_rebuilt(dataset, tmp_path, damage):
    oid = _obj_ids(dataset)[0]
    cached_object(dataset, oid, tmp_path)
    (entry,) = _entries(tmp_path)
    data = entry / "data.bin"
    size = data.stat().st_size
    if damage == "truncate":
        with open(data, "r+b") as f:
            f.truncate(size // 2)
    elif damage == "meta":
        (entry / "meta.json").write_text("{not json")
    elif damage == "shape":  # meta.json claims an array larger than the data file holds
        meta = json.loads((entry / "meta.json").read_text())
        meta["arrays"]["index_xyz"][1] = [3, size]
        (entry / "meta.json").write_text(json.dumps(meta))
    else:
        shutil.rmtree(entry)
        entry.mkdir()
    obj = cached_object(dataset, oid, tmp_path)
    _assert_same_object(obj, load_object(dataset, oid))
    (again,) = _entries(tmp_path)
    assert again.name == entry.name and (again / "data.bin").stat().st_size == size


def test_stale_entry_is_replaced(dataset, tmp_path):
    oid = _obj_ids(dataset)[0]
    npz = dataset / "dense_point_clouds" / f"{oid:03d}.npz"
    before = cached_object(dataset, oid, tmp_path)
    (old,) = _entries(tmp_path)
    with np.load(npz) as z:
        pts = np.asarray(z["points"])
    np.savez(npz, points=pts[: len(pts) // 2])  # a different dense cloud, same file name
    after = cached_object(dataset, oid, tmp_path)
    (new,) = _entries(tmp_path)
    assert new.name != old.name and not old.exists()
    assert after.dense.shape[0] == len(pts) // 2 != before.dense.shape[0]
    _assert_same_object(after, load_object(dataset, oid))


def test_stale_scene_entry_is_replaced(dataset, tmp_path):
    ds = Dataset(dataset, index_cache=tmp_path)
    gt = ds.load_scene(SCENE, CAMERA)
    f = ds.scene_path(SCENE, CAMERA) / "cam0_wrt_table.npy"
    T = np.load(f)
    T[:3, 3] += 0.01
    np.save(f, T)
    gt2 = Dataset(dataset, index_cache=tmp_path).load_scene(SCENE, CAMERA)
    direct = Dataset(dataset, index_cache=False).load_scene(SCENE, CAMERA)
    assert not np.array_equal(gt.table_to_camera, gt2.table_to_camera)
    assert np.array_equal(gt2.table_to_camera, direct.table_to_camera)
    assert np.array_equal(gt2.poses, direct.poses) and gt2.obj_ids == direct.obj_ids
    assert len(_entries(tmp_path, "scene")) == 1


def _build_in_child(root: str, oid: int, cache: str, barrier, q) -> None:
    barrier.wait()
    obj = cached_object(root, oid, Path(cache))
    q.put((os.getpid(), int(obj.dense.shape[0]), float(np.asarray(obj.dense_index.xyz).sum())))


def test_racing_builders_share_one_entry(dataset, tmp_path):
    oid = _obj_ids(dataset)[0]
    ctx = mp.get_context("spawn")
    n = 4
    barrier, q = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=_build_in_child, args=(str(dataset), oid, str(tmp_path), barrier, q)) for _ in range(n)]
    for p in procs:
        p.start()
    out = [q.get(timeout=120) for _ in range(n)]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    assert len({(m, s) for _, m, s in out}) == 1  # every builder saw the same data
    assert len(_entries(tmp_path)) == 1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith((".tmp-", ".trash-"))]
    _assert_same_object(cached_object(dataset, oid, tmp_path), load_object(dataset, oid))


def test_cache_location(dataset, tmp_path, monkeypatch):
    monkeypatch.delenv(index_cache.ENV, raising=False)
    assert index_cache.cache_dir(dataset) == (dataset / index_cache.DIR_NAME).resolve()
    assert index_cache.cache_dir(dataset, False) is None
    monkeypatch.setenv(index_cache.ENV, "off")
    assert index_cache.cache_dir(dataset) is None
    assert Dataset(dataset).index_cache_dir is None
    monkeypatch.setenv(index_cache.ENV, str(tmp_path / "elsewhere"))
    assert index_cache.cache_dir(dataset) == tmp_path / "elsewhere"
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    assert index_cache.cache_dir(dataset, not_a_dir) is None  # unusable: no cache, not an error


def test_read_only_dataset_uses_user_cache(dataset, tmp_path, monkeypatch):
    """A dataset folder that cannot be written (root passes permission bits, so the check is
    stubbed) caches under $XDG_CACHE_HOME; the dataset folder is not touched."""
    monkeypatch.delenv(index_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    real_access = os.access
    monkeypatch.setattr(index_cache.os, "access",
                        lambda p, mode: False if Path(p).resolve() == dataset.resolve() else real_access(p, mode))
    where = index_cache.cache_dir(dataset)
    assert where is not None and (tmp_path / "xdg" / "suctionboard" / "index") in where.parents
    ds = Dataset(dataset)
    ds.load_scene(SCENE, CAMERA)
    assert _entries(where) and not (dataset / index_cache.DIR_NAME).exists()


def test_unwritable_cache_falls_back_to_memory(dataset, tmp_path, monkeypatch):
    oid = _obj_ids(dataset)[0]

    def fail(*a, **k):
        raise OSError(28, "No space left on device")

    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setattr(index_cache, "_layout", fail)
    obj = cached_object(dataset, oid, cache)
    _assert_same_object(obj, load_object(dataset, oid))
    assert not list(cache.iterdir())  # nothing half-written left behind


def test_cli_eval_with_and_without_cache(golden_dir, tmp_path, monkeypatch, capsys):
    """``suctionboard eval`` caches in a writable dataset folder by default, and
    ``--no-index-cache`` neither reads nor writes it; both print the same summary."""
    from suctionboard.cli import main

    monkeypatch.delenv(index_cache.ENV, raising=False)
    ds, sub = store.renumbered_view_subset(golden_dir, CASE, tmp_path / "in")
    args = ["eval", "--root", str(ds), "--dump", str(sub), "--camera", CAMERA, "--scenes", str(SCENE), "--json"]
    assert main(args + ["--no-index-cache"]) == 0
    off = json.loads(capsys.readouterr().out)
    assert not (ds / index_cache.DIR_NAME).exists()
    monkeypatch.delenv(index_cache.ENV, raising=False)  # the flag set it for the run
    assert main(args) == 0
    on = json.loads(capsys.readouterr().out)
    assert _entries(ds / index_cache.DIR_NAME) and _entries(ds / index_cache.DIR_NAME, "scene")
    assert on["splits"] == off["splits"] and on["scenes"] == off["scenes"] and on["scenes"]


def test_prebuild_builds_every_entry(dataset, tmp_path):
    built = index_cache.prebuild(dataset, tmp_path / "c")
    ds = Dataset(dataset, index_cache=False)
    scenes = [(s, c) for s in ds.manifest.test_scenes() for c in ds.manifest.cameras if ds.scene_path(s, c).is_dir()]
    objects = {i for s, c in scenes for i in ds.load_scene(s, c).obj_ids}
    assert built["scenes"] == len(scenes) > 0 and built["objects"] == len(objects) > 0
    assert len(_entries(tmp_path / "c")) == len(objects) and len(_entries(tmp_path / "c", "scene")) == len(scenes)
