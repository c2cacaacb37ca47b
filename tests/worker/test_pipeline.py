"""The pipeline steps in-process (no broker): same numbers as ``evaluate()``, idempotence, cancel,
superseded runs, rerun history, and the reaper's three outcomes."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

import pytest

from server.db import session_scope
from server.models import Submission, utcnow
from server.states import start_rerun, transition
from tests.worker import helpers
from tests.worker.checks import assert_finished_like_reference
from worker import pipeline
from worker.reaper import MAX_REQUEUES, reap_stuck


@pytest.fixture
def svc(service_factory, sqlite_url: str):  # type: ignore[no-untyped-def]
    return service_factory(sqlite_url, "memory://")


def _run_all(settings: Any, sid: int, run: int = 1, finish: bool = True) -> list[bool]:
    plan = pipeline.prepare(settings, sid, run)
    assert plan.scenes
    completes = [pipeline.score(settings, sid, run, scene) for scene in plan.scenes]
    if finish:
        assert pipeline.finish(settings, sid, run)
    return completes


def test_pipeline_matches_evaluate_and_is_idempotent(svc, tiny_zip: Path, reference) -> None:  # type: ignore[no-untyped-def]
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    completes = _run_all(svc.settings, sid, finish=False)
    assert completes[-1] is True and not any(completes[:-1])  # only the last scene completes the run
    assert helpers.state(svc.settings, sid)["status"] == "running"
    # re-delivered scene task: nothing re-scored, still one row per scene
    scene = reference["scene_ids"][0]
    assert pipeline.score(svc.settings, sid, 1, scene) is True
    assert pipeline.finish(svc.settings, sid, 1)
    assert not pipeline.finish(svc.settings, sid, 1)  # already finished
    st = assert_finished_like_reference(svc.settings, sid, reference)
    assert st["validation_report"]["ok"] is True
    statuses = [e[1] for e in helpers.events(svc.settings, sid)]
    assert statuses == ["uploaded", "validating", "queued", "running", "finished"]


def test_cancel_and_superseded_runs_do_nothing(svc, tiny_zip: Path) -> None:  # type: ignore[no-untyped-def]
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    plan = pipeline.prepare(svc.settings, sid, 1)
    with session_scope(svc.settings) as s:
        transition(s, s.get(Submission, sid), "cancelled", "by owner")
    assert pipeline.score(svc.settings, sid, 1, plan.scenes[0]) is False
    assert helpers.scene_rows(svc.settings, sid) == []
    with session_scope(svc.settings) as s:
        start_rerun(s, s.get(Submission, sid))
    assert pipeline.prepare(svc.settings, sid, 1).scenes == []  # run 1 is superseded
    assert helpers.state(svc.settings, sid)["status"] == "uploaded"


def test_rerun_keeps_old_results(svc, tiny_zip_of, reference_of) -> None:  # type: ignore[no-untyped-def]
    reference = reference_of(["test_novel"])
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip_of(["test_novel"]), splits=["test_novel"])
    _run_all(svc.settings, sid)
    with session_scope(svc.settings) as s:
        start_rerun(s, s.get(Submission, sid))
    _run_all(svc.settings, sid, run=2)
    assert_finished_like_reference(svc.settings, sid, reference)
    runs = [r for r, _ in helpers.scene_rows(svc.settings, sid)]
    n = len(reference["scene_ids"])
    assert runs == [1] * n + [2] * n
    assert helpers.split_results(svc.settings, sid, run=1) == helpers.split_results(svc.settings, sid, run=2)


def test_reaper_finishes_requeues_then_fails(svc, tiny_zip: Path, reference) -> None:  # type: ignore[no-untyped-def]
    later = utcnow() + dt.timedelta(seconds=svc.settings.stuck_after_seconds + 5)
    # a run whose aggregate was lost: every scene row present -> the reaper finishes it
    done = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    _run_all(svc.settings, done, finish=False)
    # a submission whose broker message was lost -> re-queued, and failed after MAX_REQUEUES
    lost = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    sent: list[tuple[int, int]] = []
    actions = reap_stuck(svc.settings, enqueue=lambda sid, run: sent.append((sid, run)), now=later)
    assert {(a.submission_id, a.action) for a in actions} == {(done, "finished"), (lost, "requeued")}
    assert sent == [(lost, 1)]
    assert_finished_like_reference(svc.settings, done, reference)
    assert reap_stuck(svc.settings, enqueue=sent.append, now=utcnow()) == []  # just touched: not stuck
    for i in range(MAX_REQUEUES - 1):
        reap_stuck(svc.settings, enqueue=lambda sid, run: sent.append((sid, run)),
                   now=later + dt.timedelta(seconds=(i + 1) * 100))
    assert len(sent) == MAX_REQUEUES
    final = reap_stuck(svc.settings, enqueue=lambda sid, run: sent.append((sid, run)),
                       now=later + dt.timedelta(seconds=1000))
    assert [a.action for a in final] == ["failed"]
    st = helpers.state(svc.settings, lost)
    assert st["status"] == "failed" and "re-queues by the reaper" in st["reason"] and "uploaded" in st["reason"]


def test_interrupted_scene_attempts_fail_the_submission_at_the_limit(svc, tiny_zip: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Attempts that end in Python (even with an error) are taken back; attempts whose end is never
    recorded (the process died) accumulate, and at ``max_scene_crashes`` the scene is not tried
    again: the submission fails with the reason."""
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    plan = pipeline.prepare(svc.settings, sid, 1)
    scene = plan.scenes[0]

    def boom(*_args):  # type: ignore[no-untyped-def]
        raise RuntimeError("boom")

    monkeypatch.setattr(pipeline, "_score_scene", boom)
    for _ in range(svc.settings.max_scene_crashes + 2):  # ordinary errors never count
        with pytest.raises(RuntimeError):
            pipeline.score(svc.settings, sid, 1, scene)
    assert helpers.state(svc.settings, sid)["status"] == "running"
    # the worker "dies" inside the scoring: the end of the attempt is never recorded
    monkeypatch.setattr(pipeline, "_end_scene_attempt", lambda *_args: None)
    for _ in range(svc.settings.max_scene_crashes):
        with pytest.raises(RuntimeError):
            pipeline.score(svc.settings, sid, 1, scene)
    assert helpers.state(svc.settings, sid)["status"] == "running"
    calls = []
    monkeypatch.setattr(pipeline, "_score_scene", lambda *a: calls.append(a))
    with pytest.raises(pipeline.SubmissionFailed):  # the task reports a FAILURE to Celery
        pipeline.score(svc.settings, sid, 1, scene)
    assert calls == []  # not tried again
    st = helpers.state(svc.settings, sid)
    assert st["status"] == "failed"
    assert f"scene {scene}: scoring was interrupted {svc.settings.max_scene_crashes} times" in st["reason"]
