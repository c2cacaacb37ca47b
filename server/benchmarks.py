"""Registering a dataset folder as a benchmark (used by ``suctionboard admin add-benchmark``)."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from evaluator.dataset import ground_truth_sha256, load_manifest
from evaluator.protocol import TEST_SPLITS
from server.access import train_scenes_of
from server.models import DEFAULT_DETAIL_LEVEL, DETAIL_LEVELS, Benchmark


class BenchmarkError(ValueError):
    pass


def same_data(a_root: str, a_gt: str | None, b_root: str, b_gt: str | None) -> bool:
    """Do two benchmarks read the same scenes: the same dataset folder, or the same ground-truth hash?"""
    return Path(a_root).resolve() == Path(b_root).resolve() or (a_gt is not None and a_gt == b_gt)


def hidden_overlaps(session: Session, name: str, root: str, gt: str | None, test_scenes: set[int],
                    train_scenes: frozenset[int]) -> list[str]:
    """What registering ``name`` (these scenes of that data) would reveal of another registered
    benchmark over the same data (:func:`same_data`): its hidden (test) scenes that ``name`` lists
    at all (public as train, or test under its own detail level, probing budget and board), and
    ``name``'s test scenes that the other one publishes as train (not hidden at all). One line each."""
    found = []
    for other in session.scalars(select(Benchmark).where(Benchmark.name != name).order_by(Benchmark.name)):
        if not same_data(root, gt, other.root, other.gt_sha256):
            continue
        hidden = set(other.scene_ids())
        shared = sorted((test_scenes | set(train_scenes)) & hidden)
        if shared:
            found.append(f"scene(s) {_ids(shared)} are hidden test scenes of benchmark {other.name!r} over the same data")
        public = sorted(test_scenes & set(train_scenes_of(other.manifest)))
        if public:
            found.append(f"scene(s) {_ids(public)} are public train scenes of benchmark {other.name!r} "
                         "over the same data")
    return found


def _ids(ids: list[int]) -> str:
    return ", ".join(map(str, ids[:10])) + (f" and {len(ids) - 10} more" if len(ids) > 10 else "")


def register_benchmark(session: Session, name: str, root: str | Path, detail_level: str = DEFAULT_DETAIL_LEVEL,
                       update: bool = False, allow_overlap: bool = False,
                       warnings: list[str] | None = None) -> Benchmark:
    """Read ``root``'s manifest and store (or with ``update``, refresh) benchmark ``name``.

    The GT hash is the manifest's ``gt_sha256`` or, if absent, computed over the hidden files.
    Only test splits are stored (``train`` is never evaluated). A benchmark whose scenes overlap
    another registered benchmark's hidden scenes (:func:`hidden_overlaps`) is refused, unless
    ``allow_overlap`` (the admin knows what they do): then each overlap is appended to ``warnings``.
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
    overlaps = hidden_overlaps(session, name, str(root_path), gt, {s for ids in splits.values() for s in ids},
                               train_scenes_of(manifest.to_dict()))
    if overlaps and not allow_overlap:
        raise BenchmarkError(f"benchmark {name!r} over {root_path} would reveal hidden scenes: " + "; ".join(overlaps)
                             + " (register anyway with --allow-hidden-overlap / allow_overlap)")
    if warnings is not None:
        warnings.extend(overlaps)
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
