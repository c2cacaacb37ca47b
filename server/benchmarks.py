"""Registering a dataset folder as a benchmark (used by ``suctionboard admin add-benchmark``)."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from evaluator.dataset import ground_truth_sha256, load_manifest
from evaluator.protocol import TEST_SPLITS
from server.models import DEFAULT_DETAIL_LEVEL, DETAIL_LEVELS, Benchmark


class BenchmarkError(ValueError):
    pass


def register_benchmark(session: Session, name: str, root: str | Path, detail_level: str = DEFAULT_DETAIL_LEVEL,
                       update: bool = False) -> Benchmark:
    """Read ``root``'s manifest and store (or with ``update``, refresh) benchmark ``name``.

    The GT hash is the manifest's ``gt_sha256`` or, if absent, computed over the hidden files.
    Only test splits are stored (``train`` is never evaluated).
    """
    if detail_level not in DETAIL_LEVELS:
        raise BenchmarkError(f"detail level must be one of {', '.join(DETAIL_LEVELS)}")
    root_path = Path(root).resolve()
    if not root_path.is_dir():
        raise BenchmarkError(f"dataset root {root_path} is not a directory")
    manifest = load_manifest(root_path)
    gt = manifest.gt_sha256 or ground_truth_sha256(root_path, manifest)
    splits = {s: [int(i) for i in manifest.splits[s]] for s in TEST_SPLITS if manifest.splits.get(s)}
    if not splits:
        raise BenchmarkError(f"{root_path}: manifest has no test scenes")
    bench = session.scalar(select(Benchmark).where(Benchmark.name == name))
    if bench is not None and not update:
        raise BenchmarkError(f"benchmark {name!r} already exists (use --update to refresh it)")
    if bench is None:
        bench = Benchmark(name=name)
        session.add(bench)
    bench.root = str(root_path)
    bench.manifest = manifest.to_dict()
    bench.gt_sha256 = gt
    bench.cameras = list(manifest.cameras)
    bench.splits = splits
    bench.views_per_scene = int(manifest.views_per_scene)
    bench.detail_level = detail_level
    session.flush()
    return bench
