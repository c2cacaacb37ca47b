"""Who may see or change what (one place for the authorisation rules).

- A submission is visible to its owner and admins; to everyone else (incl. anonymous) only when
  it is public and not hidden. Invisible submissions answer 404 (existence is not leaked).
- Owner: edit method metadata and public/private, cancel. Admin: everything, incl. baseline flag,
  hide, rerun.
- Per-scene results follow the benchmark's ``detail_level`` (admins always see them); the
  validation report is shown to the owner and admins only.
"""

from __future__ import annotations

from server.models import Benchmark, Submission, User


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
    return benchmark.detail_level in ("per_scene", "full")


ADMIN_FIELDS = frozenset({"is_baseline", "hidden"})
