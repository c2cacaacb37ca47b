"""Per-process, bounded caches of datasets and scene ground truth.

A worker process scores many scenes of many submissions against a few benchmarks. Loading a
scene's ground truth (voxelised models, dense clouds, poses) is the expensive part of a cold
start, so both the ``evaluator.dataset.Dataset`` objects (which cache per-object data such as
KD-trees and voxelised models, shared by every scene that contains the object) and the
per-(scene, camera) ``SceneGT`` are kept in LRU caches. The scene cache is bounded by the number
of entries AND by an estimate of the bytes its arrays hold, so a long-lived worker never grows
without limit. Keys include the benchmark's ground-truth hash, so a re-generated dataset at the
same path is never served from a stale cache.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from typing import Any, Generic, TypeVar

import numpy as np
from cachetools import LRUCache

V = TypeVar("V")

#: defaults (a 256-view official scene's ground truth is a few tens of MiB)
DEFAULT_MAX_DATASETS = 4
DEFAULT_MAX_SCENES = 16
DEFAULT_MAX_SCENE_BYTES = 1024 * 1024 * 1024  # 1 GiB


def nbytes_of(obj: Any) -> int:
    """Approximate bytes held by the numpy arrays inside ``obj`` (arrays, lists/tuples/dicts, attributes)."""
    seen: set[int] = set()

    def walk(o: Any, depth: int) -> int:
        if depth > 4 or id(o) in seen:
            return 0
        seen.add(id(o))
        if isinstance(o, np.ndarray):
            return int(o.nbytes)
        if isinstance(o, dict):
            return sum(walk(v, depth + 1) for v in o.values())
        if isinstance(o, (list, tuple)):
            return sum(walk(v, depth + 1) for v in o)
        attrs = getattr(o, "__dict__", None)
        if attrs is None and hasattr(o, "__slots__"):
            attrs = {k: getattr(o, k, None) for k in o.__slots__}
        if attrs:
            return sum(walk(v, depth + 1) for v in attrs.values())
        return 0

    return walk(obj, 0)


def scene_nbytes(gt: Any) -> int:
    """Bytes a ``SceneGT`` holds of its own: poses and table transforms (its objects belong to the
    ``Dataset``'s per-object cache, which is bounded separately)."""
    return sum(int(getattr(gt, name).nbytes) for name in ("poses", "table_to_camera") if hasattr(gt, name)) \
        or nbytes_of(gt)


class BoundedLRU(Generic[V]):
    """A thread-safe LRU mapping bounded by entry count and by total ``size_of(value)`` bytes
    (a ``cachetools.LRUCache`` sized in bytes when ``max_bytes`` is given, in entries otherwise).

    ``get_or_load(key, loader)`` returns the cached value or calls ``loader()`` (outside the lock)
    and caches it. An entry larger than ``max_bytes`` is returned but not cached.
    """

    def __init__(self, max_entries: int, max_bytes: int | None = None,
                 size_of: Callable[[Any], int] = nbytes_of) -> None:
        if max_entries < 1:
            raise ValueError("max_entries must be >= 1")
        self.max_entries = max_entries
        self.max_bytes = max_bytes
        self._data: LRUCache[Hashable, V] = (LRUCache(max_entries) if max_bytes is None
                                               else LRUCache(max_bytes, getsizeof=size_of))
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._data)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._data

    @property
    def total_bytes(self) -> int:
        return int(self._data.currsize) if self.max_bytes is not None else 0

    def get_or_load(self, key: Hashable, loader: Callable[[], V]) -> V:
        with self._lock:
            try:
                value = self._data[key]  # refreshes its recency
            except KeyError:
                self.misses += 1
            else:
                self.hits += 1
                return value
        value = loader()
        with self._lock:
            try:
                self._data[key] = value  # evicts the least recent entries to fit its size
            except ValueError:  # larger than max_bytes on its own
                return value
            while len(self._data) > self.max_entries:
                self._data.popitem()
        return value

    def clear(self) -> None:
        with self._lock:
            self._data.clear()
            self.hits = self.misses = 0


class GroundTruthCache:
    """Datasets by (root, gt hash) and scenes by (root, gt hash, scene id, camera), both bounded."""

    def __init__(self, max_datasets: int = DEFAULT_MAX_DATASETS, max_scenes: int = DEFAULT_MAX_SCENES,
                 max_scene_bytes: int = DEFAULT_MAX_SCENE_BYTES) -> None:
        self.datasets: BoundedLRU[Any] = BoundedLRU(max_datasets)
        self.scenes: BoundedLRU[Any] = BoundedLRU(max_scenes, max_scene_bytes, size_of=scene_nbytes)

    def dataset(self, root: str, gt_sha256: str | None = None) -> Any:
        """The ``evaluator.dataset.Dataset`` at ``root`` (one instance per process and hash)."""
        from evaluator.dataset import Dataset

        return self.datasets.get_or_load((str(root), gt_sha256), lambda: Dataset(root))

    def scene(self, root: str, gt_sha256: str | None, scene_id: int, camera: str) -> Any:
        """The ``SceneGT`` of ``scene_id`` / ``camera`` (object frame models, object->camera poses)."""
        key = (str(root), gt_sha256, int(scene_id), camera)
        return self.scenes.get_or_load(
            key, lambda: self.dataset(root, gt_sha256).load_scene(int(scene_id), camera)
        )

    def clear(self) -> None:
        self.datasets.clear()
        self.scenes.clear()


_process_cache: GroundTruthCache | None = None
_process_lock = threading.Lock()


def process_cache() -> GroundTruthCache:
    """The cache of this process (created on first use, so each forked pool process has its own)."""
    global _process_cache
    with _process_lock:
        if _process_cache is None:
            _process_cache = GroundTruthCache()
        return _process_cache
