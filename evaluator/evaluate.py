"""Offline evaluation of a whole submission: validate → score scenes (optionally in parallel
processes) → aggregate. The same steps the worker runs, in one process tree."""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import protocol as P
from .dataset import Dataset
from .results import Results, build_results
from .scene import SceneResult, score_scene
from .submission import open_submission, view_member


@dataclass
class Evaluation:
    """Result of :func:`evaluate`: ``res`` (S,V,50,4) in the order of ``scene_ids``; ``results``
    the :class:`evaluator.results.Results` of it (what ``summary.json`` holds)."""

    scene_ids: list[int]
    camera: str
    res: np.ndarray
    results: Results
    scene_results: list[SceneResult] = field(default_factory=list)

    @property
    def summary(self) -> dict:
        """``summary.json``'s content as plain JSON-able Python (``null`` for undefined metrics)."""
        return self.results.model_dump(mode="json")

    def write(self, out: str | Path) -> None:
        """``OUT/res.npy`` (float64 (S,V,50,4)) and ``OUT/summary.json`` (strict JSON)."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        np.save(out / "res.npy", self.res)
        (out / "summary.json").write_text(self.results.to_json())


def score_submission_scene(dataset: Dataset, reader, scene_id: int, camera: str, *,
                           views: Sequence[int] | None = None, keep_nms: bool = False,
                           on_view=None) -> SceneResult:
    """Score one scene of an opened submission against the dataset's ground truth
    (``views``: a subset of the scene's view ids, default all, in that order)."""
    gt = dataset.load_scene(scene_id, camera)
    split = dataset.manifest.split_of(scene_id)
    return score_scene(gt, lambda v: reader.load(view_member(scene_id, camera, v, split)),
                       views, keep_nms=keep_nms, on_view=on_view)


# --- process pool plumbing (one Dataset per worker process, reused across its scenes)
_POOL_STATE: dict = {}


def _pool_init(root: str, dump: str) -> None:
    _POOL_STATE["dataset"] = Dataset(root)
    _POOL_STATE["reader"] = open_submission(dump)


def _pool_score(args: tuple[int, str]) -> SceneResult:
    scene_id, camera = args
    return score_submission_scene(_POOL_STATE["dataset"], _POOL_STATE["reader"], scene_id, camera)


def evaluate(root: str | Path, dump: str | Path, camera: str, scenes: Sequence[int] | None = None,
             workers: int = 1, progress: bool = False, n_boot: int = 1000, seed: int = 0) -> Evaluation:
    """Score ``dump`` on the dataset at ``root`` for one camera (no validation here; see
    :func:`evaluator.validate.validate_submission`). ``scenes`` default: every test scene."""
    dataset = Dataset(root)
    scene_ids = list(scenes) if scenes is not None else dataset.manifest.test_scenes()
    bar = None
    if progress:
        from tqdm import tqdm

        total = sum(dataset.num_views(s, camera) for s in scene_ids)
        bar = tqdm(total=total, unit="view", desc=f"scoring {camera}")
    results: dict[int, SceneResult] = {}
    if workers > 1 and len(scene_ids) > 1:
        with ProcessPoolExecutor(max_workers=workers, initializer=_pool_init,
                                 initargs=(str(root), str(dump))) as ex:
            for sid, r in zip(scene_ids, ex.map(_pool_score, [(s, camera) for s in scene_ids])):
                results[sid] = r
                if bar is not None:
                    bar.update(r.res.shape[0])
    else:
        with open_submission(dump) as reader:
            for sid in scene_ids:
                results[sid] = score_submission_scene(
                    dataset, reader, sid, camera, on_view=(lambda _v: bar.update(1)) if bar is not None else None)
    if bar is not None:
        bar.close()
    ordered = [results[s] for s in scene_ids]
    res = np.stack([r.res for r in ordered]) if ordered else np.zeros((0, 0, P.TOP_K, len(P.THRESHOLDS)))
    breakdowns = {r.scene_id: {"failures": r.failures(), "per_object": r.per_object(),
                               "exact_rechecks": r.rechecks()} for r in ordered}
    out = build_results(res, scene_ids, dataset.manifest, camera=camera, n_boot=n_boot, seed=seed,
                        breakdowns=breakdowns)
    return Evaluation(scene_ids, camera, res, out, ordered)
