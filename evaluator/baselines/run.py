"""Run a baseline over a dataset's scenes and views and write the official dump layout (PROTOCOL §1).

``<out>/<split>/scene_XXXX/<camera>/suction/XXXX.npz`` with the rows under ``arr_0``. Work is split by
scene; with ``workers > 1`` scenes run in separate processes. Files are written atomically (temporary
name, then rename), so an interrupted run never leaves a truncated view.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from tqdm import tqdm

from evaluator.baselines.normal_std import normal_std_view
from evaluator.baselines.random_baseline import random_view, view_rng
from evaluator.baselines.views import load_view_images

#: baseline name -> one-line description (the CLI's choices)
BASELINES: dict[str, str] = {
    "normal-std": "the paper's Normal-STD heuristic (depth, intrinsics and object masks only)",
    "random": "random valid depth pixels with image normals and random scores (lower bound)",
    "oracle": "ground-truth surface points scored with the evaluator's seal x wrench (upper-bound sanity entry, "
    "uses hidden GT: NOT a method)",
    "surface-noise": "noisy samples of the visible ground-truth surface with perturbed normals and random scores, "
    "1024 rows per view, no images needed (real-size submissions for benches and tests; uses hidden GT: NOT a method)",
}

ViewSolver = Callable[[int], np.ndarray]


def scene_solver(name: str, data: Path, scene_id: int, camera: str, seed: int) -> ViewSolver:
    """Function view id -> rows (N, 7) float32 for one scene of ``data``."""
    if name == "normal-std":
        return lambda view: normal_std_view(load_view_images(data, scene_id, camera, view))
    if name == "random":
        return lambda view: random_view(
            load_view_images(data, scene_id, camera, view), view_rng(seed, scene_id, view, camera)
        )
    if name == "oracle":
        from evaluator.baselines.oracle import OracleScene

        return OracleScene(data, scene_id, camera, seed).view_rows
    if name == "surface-noise":
        from evaluator.baselines.surface_noise import SurfaceNoiseScene

        return SurfaceNoiseScene(data, scene_id, camera, seed).view_rows
    raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")


def write_rows(path: Path, rows: np.ndarray) -> None:
    """Save ``rows`` under ``arr_0`` at ``path`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as handle:
        np.savez(handle, rows)
    os.replace(tmp, path)


def run_scene(
    name: str, data: Path, scene_id: int, camera: str, views: Sequence[int], out: Path, seed: int,
    on_view: Callable[[], None] | None = None,
) -> int:
    """Write one scene's views; returns the number of views written."""
    from evaluator.submission import view_member

    solve = scene_solver(name, data, scene_id, camera, seed)
    for view in views:
        write_rows(out / view_member(scene_id, camera, view), solve(view))
        if on_view is not None:
            on_view()
    return len(views)


def run_baseline(
    name: str,
    data: str | Path,
    camera: str,
    scenes: Sequence[int] | None = None,
    *,
    out: str | Path,
    workers: int = 1,
    progress: bool = True,
    seed: int = 0,
) -> Path:
    """Write baseline ``name``'s submission for ``data`` (camera ``camera``) under ``out``; returns ``out``.

    scenes: scene ids (default: the manifest's test scenes); every scene gets the manifest's
    ``views_per_scene`` views. ``seed`` only affects the random, oracle and surface-noise baselines.
    """
    from evaluator.dataset import load_manifest

    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
    data, out = Path(data), Path(out)
    if not (data / "scenes").is_dir():
        raise FileNotFoundError(f"no dataset at {data} (expected a 'scenes' folder)")
    manifest = load_manifest(data)
    if camera not in manifest.cameras:
        raise ValueError(f"camera {camera!r} is not in this dataset (has {', '.join(manifest.cameras)})")
    scene_ids = list(scenes) if scenes is not None else list(manifest.test_scenes())
    views = list(range(manifest.views_per_scene))
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(scene_ids) * len(views), desc=f"{name} {camera}", unit="view", disable=not progress)
    try:
        if workers <= 1 or len(scene_ids) <= 1:
            for scene_id in scene_ids:
                run_scene(name, data, scene_id, camera, views, out, seed, on_view=lambda: bar.update(1))
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = [
                    pool.submit(run_scene, name, data, scene_id, camera, views, out, seed) for scene_id in scene_ids
                ]
                for future in as_completed(futures):
                    bar.update(future.result())
    finally:
        bar.close()
    return out
