"""Who may see what on the web pages (pure policy functions, no I/O).

Mirrors the server/worker contract: per-suction outcomes of hidden test scenes are exposed only
when the benchmark's ``detail_level`` is ``"full"``; train (public) scenes are always inspectable.
"""

from __future__ import annotations

from dataclasses import dataclass, field

DETAIL_LEVELS: tuple[str, ...] = ("none", "per_scene", "full")


@dataclass(frozen=True)
class Viewer:
    """The authenticated user of a request (``None`` for anonymous requests)."""

    user_id: int
    name: str
    is_admin: bool = False


@dataclass(frozen=True)
class BenchmarkInfo:
    """What the web layer needs to know of a registered benchmark."""

    name: str
    root: str
    detail_level: str
    cameras: tuple[str, ...]
    #: test split name -> scene ids (the hidden ones)
    test_splits: dict[str, list[int]] = field(default_factory=dict)


@dataclass(frozen=True)
class SubmissionInfo:
    """What the web layer needs to know of one submission."""

    id: int
    owner_id: int
    benchmark: str
    camera: str
    archive_path: str | None
    is_public: bool = True
    hidden: bool = False
    status: str = "finished"  # the 3-D view shows finished (hence validated) submissions only
    run: int = 1


def split_of(benchmark: BenchmarkInfo, scene_id: int) -> str:
    """``test_*`` split of a hidden scene, else ``"train"`` (public)."""
    for name, ids in benchmark.test_splits.items():
        if scene_id in ids:
            return name
    return "train"


def may_inspect_scene(benchmark: BenchmarkInfo, scene_id: int, viewer: Viewer | None) -> bool:
    """May ``viewer`` open the 3-D view (with outcomes) of ``scene_id``?"""
    if viewer is not None and viewer.is_admin:
        return True
    if split_of(benchmark, scene_id) == "train":
        return True
    return benchmark.detail_level == "full"
