"""Leaderboard pins: an owner chooses which of a method's submissions is its leaderboard row.

A method is (owner, method name case-insensitively, benchmark, camera); it has at most one pin
(``Submission.pinned_at``). Pinning a submission unpins the method's other submissions in the same
transaction. Only the owner pins (admins included: never for someone else), and only a finished,
public, non-hidden submission. A pin counts on the leaderboard only while its submission stays
finished, public and visible (``server/leaderboard.py`` falls back to the best AP otherwise); if a
rename brings two pins into one method, the most recent pin wins. Pins and unpins are audit-logged.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import access, audit
from server.models import Submission, User, utcnow


class PinRefused(Exception):
    """A pin or unpin that may not happen: ``status_code`` (403 not the owner, 409 not pinnable) + message."""

    def __init__(self, status_code: int, message: str) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.message = message


@dataclass(frozen=True)
class PinChange:
    """Result of :func:`pin` / :func:`unpin`: the submission's pin state and who lost their pin."""

    submission: Submission
    unpinned: tuple[int, ...]  # ids of the method's other submissions whose pin was cleared


def method_key(owner_id: int, method_name: str) -> tuple[int, str]:
    """Who a leaderboard method is: (owner id, method name stripped and case-folded)."""
    return owner_id, method_name.strip().lower()


def pin_problem(sub: Submission) -> str | None:
    """Why ``sub`` cannot be pinned (a sentence), or None when it can."""
    if sub.status != "finished":
        return f"submission {sub.id} is {sub.status}: only a finished submission can be pinned"
    if not sub.is_public:
        return f"submission {sub.id} is private: only a public submission can be pinned"
    if sub.hidden:
        return f"submission {sub.id} is hidden by an admin and cannot be pinned"
    return None


def _require_owner(sub: Submission, user: User, verb: str) -> None:
    if not access.is_owner(sub, user):
        raise PinRefused(403, f"only the owner can {verb} submission {sub.id}")


def _same_method(session: Session, sub: Submission) -> list[Submission]:
    """The owner's other pinned submissions of the same method on the same benchmark and camera."""
    candidates = session.scalars(
        select(Submission).where(Submission.owner_id == sub.owner_id, Submission.benchmark_id == sub.benchmark_id,
                                 Submission.camera == sub.camera, Submission.pinned_at.is_not(None),
                                 Submission.id != sub.id)
    ).all()
    key = method_key(sub.owner_id, sub.method_name)
    return [c for c in candidates if method_key(c.owner_id, c.method_name) == key]


def pin(session: Session, sub: Submission, user: User) -> PinChange:
    """Make ``sub`` its method's leaderboard row (flushed, not committed). Raises :class:`PinRefused`."""
    _require_owner(sub, user, "pin")
    problem = pin_problem(sub)
    if problem is not None:
        raise PinRefused(409, problem)
    others = _same_method(session, sub)
    for other in others:
        other.pinned_at = None
    if sub.pinned_at is None or others:
        sub.pinned_at = utcnow()
        audit.record(session, user, "submission.pin", f"submission:{sub.id}",
                     method_name=sub.method_name, camera=sub.camera, unpinned=[o.id for o in others])
    session.flush()
    return PinChange(sub, tuple(o.id for o in others))


def unpin(session: Session, sub: Submission, user: User) -> PinChange:
    """Drop the pin of ``sub`` (its method's row is its best AP again); a no-op when not pinned."""
    _require_owner(sub, user, "unpin")
    if sub.pinned_at is not None:
        sub.pinned_at = None
        audit.record(session, user, "submission.unpin", f"submission:{sub.id}", method_name=sub.method_name,
                     camera=sub.camera)
    session.flush()
    return PinChange(sub, ())


__all__ = ["PinChange", "PinRefused", "method_key", "pin", "pin_problem", "unpin"]
