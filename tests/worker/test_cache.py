"""The per-process ground-truth cache: bounded by entries and bytes, loads each key once."""

from __future__ import annotations

import numpy as np
import pytest

from worker.cache import BoundedLRU, GroundTruthCache, nbytes_of


def test_lru_loads_once_and_evicts_least_recent() -> None:
    calls: list[str] = []
    cache: BoundedLRU[str] = BoundedLRU(max_entries=2)

    def loader(key: str):  # type: ignore[no-untyped-def]
        return lambda: calls.append(key) or key.upper()

    assert cache.get_or_load("a", loader("a")) == "A"
    assert cache.get_or_load("a", loader("a")) == "A"
    cache.get_or_load("b", loader("b"))
    cache.get_or_load("a", loader("a"))  # a is now most recent
    cache.get_or_load("c", loader("c"))  # evicts b
    assert calls == ["a", "b", "c"]
    assert "a" in cache and "c" in cache and "b" not in cache
    assert (cache.hits, cache.misses) == (2, 3)


def test_lru_bounded_by_bytes_and_skips_oversized_values() -> None:
    cache: BoundedLRU[np.ndarray] = BoundedLRU(max_entries=10, max_bytes=1000)
    for i in range(5):
        cache.get_or_load(i, lambda: np.zeros(50))  # 400 bytes each
    assert len(cache) == 2 and cache.total_bytes == 800
    big = cache.get_or_load("big", lambda: np.zeros(1000))
    assert big.shape == (1000,) and "big" not in cache


def test_nbytes_of_walks_containers_and_attributes() -> None:
    class Holder:
        def __init__(self) -> None:
            self.a = np.zeros(10)
            self.items = [np.zeros(5), {"x": np.zeros(2)}]

    assert nbytes_of(Holder()) == 8 * 17


def test_ground_truth_cache_shares_datasets_and_scenes(tiny_dataset) -> None:  # type: ignore[no-untyped-def]
    from evaluator.dataset import load_manifest

    m = load_manifest(tiny_dataset)
    scene_a, *rest = m.test_scenes()
    cache = GroundTruthCache(max_scenes=1)
    gt1 = cache.scene(str(tiny_dataset), m.gt_sha256, scene_a, "realsense")
    assert cache.scene(str(tiny_dataset), m.gt_sha256, scene_a, "realsense") is gt1
    assert cache.dataset(str(tiny_dataset), m.gt_sha256) is cache.dataset(str(tiny_dataset), m.gt_sha256)
    if rest:
        cache.scene(str(tiny_dataset), m.gt_sha256, rest[0], "realsense")
        assert len(cache.scenes) == 1  # bounded: the first scene was evicted
    # another ground-truth hash at the same path is a different entry
    assert cache.scene(str(tiny_dataset), "other-hash", scene_a, "realsense") is not gt1


def test_lru_rejects_zero_entries() -> None:
    with pytest.raises(ValueError):
        BoundedLRU(0)
