"""The state machine: allowed edges, timestamps, events, reasons, reruns."""

from __future__ import annotations

import pytest

from server.models import Benchmark, Submission, SubmissionEvent, User
from server.states import ALLOWED, InvalidTransition, record_created, start_rerun, transition


@pytest.fixture
def session(database_url: str):  # type: ignore[no-untyped-def]
    from server.db import session_factory
    from server.settings import Settings

    s = session_factory(Settings(database_url=database_url))()
    u = User(name="u")
    b = Benchmark(name="b", root="/x", manifest={}, cameras=["realsense"], splits={"test_seen": [100]}, views_per_scene=1)
    s.add_all([u, b])
    s.flush()
    yield s
    s.rollback()
    s.close()


def _sub(session) -> Submission:  # type: ignore[no-untyped-def]
    sub = Submission(owner_id=1, benchmark_id=1, camera="realsense", splits=["test_seen"], method_name="m",
                     sha256="0" * 64, size_bytes=1)
    session.add(sub)
    session.flush()
    record_created(session, sub)
    return sub


def test_happy_path_sets_timestamps_and_events(session) -> None:  # type: ignore[no-untyped-def]
    sub = _sub(session)
    for to, col in (("validating", "validating_at"), ("queued", "queued_at"), ("running", "started_at"),
                    ("finished", "finished_at")):
        transition(session, sub, to)
        assert sub.status == to and getattr(sub, col) is not None
    session.flush()
    events = session.query(SubmissionEvent).filter_by(submission_id=sub.id).order_by(SubmissionEvent.id).all()
    assert [(e.from_status, e.to_status, e.run) for e in events] == [
        (None, "uploaded", 1), ("uploaded", "validating", 1), ("validating", "queued", 1),
        ("queued", "running", 1), ("running", "finished", 1)]
    assert sub.validating_at <= sub.queued_at <= sub.started_at <= sub.finished_at


def test_every_disallowed_edge_raises(session) -> None:  # type: ignore[no-untyped-def]
    statuses = list(ALLOWED)
    for frm in statuses:
        for to in statuses:
            sub = _sub(session)
            sub.status = frm
            sub.reused_from_id = None
            allowed = to in ALLOWED[frm] and not (frm == "uploaded" and to == "finished")
            if allowed:
                transition(session, sub, to, "because" if to == "failed" else None)
                assert sub.status == to
            else:
                with pytest.raises(InvalidTransition):
                    transition(session, sub, to, "because")
                assert sub.status == frm


def test_failed_needs_a_reason_and_keeps_it(session) -> None:  # type: ignore[no-untyped-def]
    sub = _sub(session)
    with pytest.raises(InvalidTransition, match="needs a reason"):
        transition(session, sub, "failed")
    with pytest.raises(InvalidTransition):
        transition(session, sub, "failed", "   ")
    transition(session, sub, "failed", "3 files with NaN scores")
    assert sub.status_reason == "3 files with NaN scores" and sub.finished_at is not None


def test_rerun_increments_run_and_resets_progress(session) -> None:  # type: ignore[no-untyped-def]
    sub = _sub(session)
    with pytest.raises(InvalidTransition):
        start_rerun(session, sub)
    for to in ("validating", "queued", "running", "finished"):
        transition(session, sub, to)
    sub.progress_done = 1
    start_rerun(session, sub, "evaluator upgrade")
    assert (sub.status, sub.run, sub.progress_done, sub.finished_at, sub.status_reason) == ("uploaded", 2, 0, None, None)
    session.flush()
    last = session.query(SubmissionEvent).order_by(SubmissionEvent.id.desc()).first()
    assert (last.run, last.from_status, last.to_status, last.reason) == (2, "finished", "uploaded", "evaluator upgrade")
