"""Who may see or change what (one place for the authorisation rules).

- A submission is visible to its owner and admins; to everyone else (incl. anonymous) only when
  it is public and not hidden. Invisible submissions answer 404 (existence is not leaked).
- Owner: edit method metadata and public/private, cancel. Admin: everything, incl. baseline flag,
  hide, rerun.
- Per-scene results follow the benchmark's ``detail_level`` (admins always see them); the
  validation report is shown to the owner and admins only.
- Web pages, 3-D view: per-suction outcomes of hidden test scenes only when the benchmark's
  ``detail_level`` is ``"full"`` (admins always); train (public) scenes are always inspectable.
  These rules work on the small frozen records below (``Viewer``, ``BenchmarkInfo``,
  ``SubmissionInfo``) so the web layer needs no ORM session to apply them.
- Accounts: a user is *active* (may log in, tokens work) when approved and not disabled; tokens
  are managed by their owner only; the admin console and ``/admin`` API are for admins.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from server.models import (
    DETAIL_LEVELS, FULL_DETAIL, PER_SCENE_DETAIL, ApiToken, Benchmark, Submission, User, detail_at_least,
)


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


def can_see_scenes(benchmark: Benchmark, user: User | None) -> bool:
    if user is not None and user.is_admin:
        return True
    return detail_at_least(benchmark.detail_level, PER_SCENE_DETAIL)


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
    return benchmark.detail_level == FULL_DETAIL


__all__ = [
    "ADMIN_FIELDS", "BenchmarkInfo", "DETAIL_LEVELS", "SubmissionInfo", "Viewer", "can_edit", "can_manage_token",
    "can_see_report", "can_see_scenes", "can_view", "is_owner", "may_inspect_scene", "split_of",
]
