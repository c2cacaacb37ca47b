"""The state machine: allowed edges, timestamps, events, reasons, reruns."""

from __future__ import annotations

import pytest

from server.models import Benchmark, Submission, SubmissionEvent, User
from server.states import InvalidTransition, record_created, start_rerun, transition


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


#: the state machine as the protocol of the service states it (README / server/states.py
#: docstring), written out independently of ``ALLOWED``: every edge ``transition()`` must accept
EXPECTED_EDGES = {
    ("uploaded", "validating"), ("validating", "queued"), ("queued", "running"), ("running", "finished"),
    # any non-terminal state may fail or be cancelled
    ("uploaded", "failed"), ("validating", "failed"), ("queued", "failed"), ("running", "failed"),
    ("uploaded", "cancelled"), ("validating", "cancelled"), ("queued", "cancelled"), ("running", "cancelled"),
}
STATUSES = ("uploaded", "validating", "queued", "running", "finished", "failed", "cancelled")


def test_every_edge_is_accepted_or_refused_as_specified(session) -> None:  # type: ignore[no-untyped-def]
    accepted = set()
    for frm in STATUSES:
        for to in STATUSES:
            sub = _sub(session)
            sub.status = frm
            sub.reused_from_id = None
            try:
                transition(session, sub, to, "because")
            except InvalidTransition:
                assert sub.status == frm  # a refused change changes nothing
            else:
                assert sub.status == to
                accepted.add((frm, to))
    assert accepted == EXPECTED_EDGES


def test_reuse_may_finish_an_uploaded_submission(session) -> None:  # type: ignore[no-untyped-def]
    donor, sub = _sub(session), _sub(session)
    with pytest.raises(InvalidTransition, match="reused evaluation"):
        transition(session, sub, "finished")
    sub.reused_from_id = donor.id
    transition(session, sub, "finished")
    assert sub.status == "finished" and sub.finished_at is not None


def test_only_start_rerun_goes_back_to_uploaded(session) -> None:  # type: ignore[no-untyped-def]
    for terminal in ("finished", "failed", "cancelled"):
        sub = _sub(session)
        sub.status = terminal
        with pytest.raises(InvalidTransition, match="start_rerun"):
            transition(session, sub, "uploaded", "sneaky")
        assert sub.status == terminal and sub.run == 1
        start_rerun(session, sub)
        assert (sub.status, sub.run) == ("uploaded", 2)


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
