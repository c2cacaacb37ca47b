"""Who may see or change what (one place for the authorisation rules).

- A submission is visible to its owner and admins; to everyone else (incl. anonymous) only when
  it is public and not hidden. Invisible submissions answer 404 (existence is not leaked).
- Owner: edit method metadata and public/private, cancel. Admin: everything, incl. baseline flag,
  hide, rerun.
- What a submission's results show follows the benchmark's ``detail_level`` through ONE table,
  ``server.disclosure.LEVELS`` (admins see everything); the validation report is shown to the
  owner and admins only.
- Web pages, 3-D view: per-suction outcomes of hidden scenes only when the benchmark's
  ``detail_level`` is ``"full"`` (admins always). Public are ONLY the scenes the manifest lists as
  ``train`` (the official 0-99 when the folder has no manifest, :func:`train_scenes_of`); every other
  scene of the folder is hidden, whether or not this benchmark lists it as a test scene (another
  benchmark over the same folder may hide it). What each level shows of the results:
  ``server.disclosure``.
  These rules work on the small frozen records below (``Viewer``, ``BenchmarkInfo``,
  ``SubmissionInfo``) so the web layer needs no ORM session to apply them.
- Accounts: a user is *active* (may log in, tokens work) when approved and not disabled; tokens
  are managed by their owner only; the admin console and ``/admin`` API are for admins.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from evaluator.protocol import OFFICIAL_SPLITS
from server.models import DETAIL_LEVELS, FULL_DETAIL, ApiToken, Submission, User


def is_owner(sub: Submission, user: User | None) -> bool:
    return user is not None and user.id == sub.owner_id


def can_view(sub: Submission, user: User | None) -> bool:
    if user is not None and (user.is_admin or user.id == sub.owner_id):
        return True
    return sub.is_public and not sub.hidden


def can_edit(sub: Submission, user: User | None) -> bool:
    return user is not None and (user.is_admin or user.id == sub.owner_id)


def can_see_report(sub: Submission, user: User | None) -> bool:
    return can_edit(sub, user)


ADMIN_FIELDS = frozenset({"is_baseline", "hidden"})


def can_manage_token(token: ApiToken, user: User | None) -> bool:
    """Only a token's owner lists or revokes it (admins disable accounts instead)."""
    return user is not None and token.user_id == user.id


# ----------------------------------------------------------------------------- web pages (3-D view)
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
    #: the public scenes (the manifest's ``train`` list); empty by default: nothing public
    train_scenes: frozenset[int] = frozenset()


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


#: the split name of public scenes
TRAIN_SPLIT = "train"


def train_scenes_of(manifest: dict[str, Any] | None) -> frozenset[int]:
    """The public scenes of a benchmark: its manifest's ``train`` list, read the way the evaluator
    reads a manifest (a manifest without ``splits`` is the official benchmark: train 0-99; one with
    ``splits`` but no ``train`` has no public scene). A scene also listed in a test split is hidden."""
    splits = (manifest or {}).get("splits")
    if not isinstance(splits, dict):  # as ``evaluator.dataset.Manifest``: no splits = the official ones
        splits = OFFICIAL_SPLITS
    tests = {int(s) for name, ids in splits.items() if name != TRAIN_SPLIT for s in ids}
    return frozenset(int(s) for s in splits.get(TRAIN_SPLIT, ()) if int(s) not in tests)


def scene_split(test_splits: dict[str, list[int]], train_scenes: frozenset[int], scene_id: int) -> str | None:
    """The split of ``scene_id``: its test split, ``"train"`` when public, None when the benchmark
    lists it nowhere (then it is hidden too). The one rule; the web layer and the worker call it."""
    for name, ids in test_splits.items():
        if name != TRAIN_SPLIT and scene_id in ids:
            return name
    return TRAIN_SPLIT if scene_id in train_scenes else None


def split_of(benchmark: BenchmarkInfo, scene_id: int) -> str | None:
    """``test_*`` split of a test scene, ``"train"`` for a public one, None for any other scene."""
    return scene_split(benchmark.test_splits, benchmark.train_scenes, scene_id)


def may_score_hidden(detail_level: str, split: str | None, is_admin: bool) -> bool:
    """May per-suction outcomes of a scene of split ``split`` be computed for a requester? Public
    (train) scenes always; this benchmark's test scenes at level ``full``; anything else (a scene
    the benchmark does not list, maybe another benchmark's hidden one) only for admins."""
    if is_admin or split == TRAIN_SPLIT:
        return True
    return split is not None and detail_level == FULL_DETAIL


def may_inspect_scene(benchmark: BenchmarkInfo, scene_id: int, viewer: Viewer | None) -> bool:
    """May ``viewer`` open the 3-D view (with outcomes) of ``scene_id``?"""
    return may_score_hidden(benchmark.detail_level, split_of(benchmark, scene_id),
                            viewer is not None and viewer.is_admin)


__all__ = [
    "ADMIN_FIELDS",
    "DETAIL_LEVELS",
    "TRAIN_SPLIT",
    "BenchmarkInfo",
    "SubmissionInfo",
    "Viewer",
    "can_edit",
    "can_manage_token",
    "can_see_report",
    "can_view",
    "is_owner",
    "may_inspect_scene",
    "may_score_hidden",
    "scene_split",
    "split_of",
    "train_scenes_of",
]
