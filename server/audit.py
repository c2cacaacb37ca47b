"""The admin audit log: ``record()`` appends one entry; rows are never updated or deleted.

Changes made outside HTTP (``suctionboard admin ...`` and the start-up bootstrap) are recorded by
``record_cli()`` with the actor :data:`CLI_ACTOR` (no user id: whoever has shell access to the
server's settings).

A ``before_flush`` hook on every ORM session refuses changes to existing ``AuditEntry`` rows, so
the append-only rule holds for all code going through SQLAlchemy sessions.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import event
from sqlalchemy.orm import Session

from server.models import AuditEntry, User, utcnow


CLI_ACTOR = "cli"


class AuditLogIsAppendOnly(RuntimeError):
    pass


def record(session: Session, actor: User, action: str, target: str, **details: Any) -> AuditEntry:
    """Append ``actor`` did ``action`` on ``target`` (e.g. ``"user:3"``) now; flushed, not committed."""
    entry = AuditEntry(at=utcnow(), actor_id=actor.id, actor_name=actor.name, action=action, target=target,
                       details=details or None)
    session.add(entry)
    session.flush()
    return entry


def record_cli(session: Session, action: str, target: str, **details: Any) -> AuditEntry:
    """Append a change made on the command line (actor :data:`CLI_ACTOR`); flushed, not committed."""
    entry = AuditEntry(at=utcnow(), actor_id=None, actor_name=CLI_ACTOR, action=action, target=target,
                       details=details or None)
    session.add(entry)
    session.flush()
    return entry


@event.listens_for(Session, "before_flush")
def _refuse_audit_changes(session: Session, _ctx: Any, _instances: Any) -> None:
    for obj in list(session.dirty) + list(session.deleted):
        if isinstance(obj, AuditEntry) and (obj in session.deleted or session.is_modified(obj)):
            raise AuditLogIsAppendOnly("audit log entries cannot be changed or deleted")
