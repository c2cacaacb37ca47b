"""The worker's steps as plain functions over the database (the Celery tasks in ``tasks.py`` wrap them).

    prepare(): uploaded -> validating -> (validator on the stored archive) -> queued | failed
    score():   queued -> running (first scene); score one scene; upsert its row; count rows
    finish():  all scene rows present -> evaluator.results.build_results (per split, bootstrap CIs) -> finished

Every step locks the submission row first (``results.lock_submission``), checks the run number
and status, and does nothing for cancelled, finished or superseded runs. Long computations
(validation, scoring, bootstrap) run OUTSIDE database transactions; the result is written in a
short locked transaction that re-checks the status. Completion is decided in the same
transaction that inserts a scene row (count of this run's rows == number of scenes), so the last
scene to finish triggers aggregation without a chord callback that a dead worker could lose.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import os
import random
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from evaluator.jsonsafe import json_safe
from server.db import session_scope
from server.disclosure import mostly_empty
from server.models import AGGREGATION_STEP, TERMINAL_STATUSES, VALIDATION_STEP, Benchmark, SceneResult, Submission, utcnow
from server.settings import Settings
from server.states import transition
from worker import results, view_store
from worker.cache import process_cache
from worker.errors import TRANSIENT_ERRORS, PermanentFailure, Stop, SubmissionFailed, TransientStepError, is_transient

__all__ = ["Job", "PermanentFailure", "Plan", "Stop", "SubmissionFailed", "fail", "finish", "prepare", "score"]

log = logging.getLogger(__name__)

#: seconds between heartbeat / cancellation checks while a scene is being scored
HEARTBEAT_EVERY_S = 5.0

T = TypeVar("T")


def with_db_retry(settings: Settings, fn: Callable[[], T], what: str) -> T:
    """``fn()`` (one database transaction), retried in place on transient errors (locked,
    read-only, restarting) with backoff 0.5 s … 5 s for up to ``settings.db_retry_seconds``;
    the last transient error is raised after that, any other error at once."""
    deadline = time.monotonic() + settings.db_retry_seconds
    delay = 0.5
    while True:
        try:
            return fn()
        except Exception as exc:  # re-raised unless transient
            if not is_transient(exc) or time.monotonic() + delay > deadline:
                raise
            log.warning("%s: transient database error, retrying in %.1f s: %s", what, delay,
                        str(exc).splitlines()[0][:200])
            time.sleep(delay * random.uniform(0.8, 1.0))
            delay = min(delay * 2, 5.0)


def holder_name() -> str:
    """``host:pid`` of this process (recorded on the attempts it holds)."""
    return f"{socket.gethostname()}:{os.getpid()}"[:200]


def holder_alive(holder: str) -> bool:
    """Whether the process a ``host:pid`` holder names may still be running its attempt.

    On this host the pid is checked: gone, a zombie, or this very process (which is not running
    the step: it is about to begin it) count as dead. Another host's holder, or a holder that
    cannot be parsed, is trusted while its lease lasts (the sweep re-queues it once it runs out)."""
    host, _, pid_text = holder.rpartition(":")
    if host != socket.gethostname() or not pid_text.isdigit():
        return True
    pid = int(pid_text)
    if pid == os.getpid() or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    try:  # a killed process not yet reaped by its parent still answers kill(0)
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[:1] != ["Z"]


def held_elsewhere(session: Any, submission_id: int, run: int, step: int, what: str) -> bool:
    """Whether another live process (:func:`holder_alive`) holds a live attempt at this step (logged,
    ``what`` naming the step). A duplicate message for such a step (a re-queue by the reaper, a
    re-delivery) must not start a second attempt: each open attempt counts as a possible crash."""
    holder = results.live_holder(session, submission_id, run, step, utcnow())
    if holder is None or not holder_alive(holder):
        return False
    log.info("submission %s run %s: %s already running in %s; duplicate message dropped", submission_id, run,
             what, holder)
    return True


def lease_deadline(settings: Settings) -> dt.datetime:
    """End of a lease taken or renewed now (UTC)."""
    return utcnow() + dt.timedelta(seconds=settings.lease_seconds)


class Attempt:
    """One attempt at a step (scene id, ``VALIDATION_STEP`` or ``AGGREGATION_STEP``) of a run.

    Begin it inside the caller's locked transaction (:meth:`begin`); while the work runs
    (:meth:`running`) a thread renews its lease every ``lease_renew_seconds``, so the sweep sees
    a live attempt and re-queues the step only once its worker is gone. Release it in the
    caller's final transaction (:meth:`release_in`, then set ``released``); any other ending
    releases it in a transaction of its own, and if the database is away then, raises
    :class:`TransientStepError` so the task's retry takes it back (never counted as a crash).
    """

    def __init__(self, settings: Settings, submission_id: int, run: int, step: int) -> None:
        self.settings, self.submission_id, self.run, self.step = settings, submission_id, run, step
        self.released = False
        self._stop = threading.Event()

    def begin(self, session: Any) -> None:
        results.begin_attempt(session, self.submission_id, self.run, self.step,
                              lease_until=lease_deadline(self.settings), holder=holder_name())

    def release_in(self, session: Any) -> None:
        results.end_attempt(session, self.submission_id, self.run, self.step)

    def _renew_loop(self) -> None:
        while not self._stop.wait(self.settings.lease_renew_seconds):
            try:
                with session_scope(self.settings) as s:
                    results.renew_lease(s, self.submission_id, self.run, self.step, lease_deadline(self.settings))
            except Exception as exc:  # noqa: BLE001 -- a hiccup: the next renewal tries again
                log.warning("submission %s run %s: lease of step %s not renewed: %s", self.submission_id,
                            self.run, self.step, str(exc).splitlines()[0][:200])

    @contextmanager
    def running(self) -> Iterator[Attempt]:
        renewer = threading.Thread(target=self._renew_loop, name=f"lease-{self.submission_id}-{self.step}",
                                   daemon=True)
        renewer.start()
        try:
            yield self
        except BaseException as exc:
            self._stop.set()
            renewer.join()
            if not self.released:
                self._release_alone(exc)
            raise
        else:
            self._stop.set()
            renewer.join()
            if not self.released:
                self._release_alone(None)

    def _release_alone(self, cause: BaseException | None) -> None:
        try:
            _end_scene_attempt(self.settings, self.submission_id, self.run, self.step)
        except Exception as exc:
            if is_transient(exc):
                raise TransientStepError(self.step, exc) from (cause or exc)
            raise
        self.released = True


@dataclasses.dataclass(frozen=True)
class Job:
    """What a step needs to know about a submission, copied out of the database session."""

    submission_id: int
    run: int
    status: str
    camera: str
    archive: Path
    root: str
    gt_sha256: str | None
    manifest: dict[str, Any]
    views_per_scene: int
    scenes: dict[int, str]  # scene id -> test split, for the submission's selected splits

    @property
    def scene_ids(self) -> list[int]:
        return sorted(self.scenes)


def archive_path(settings: Settings, stored: str | None) -> Path:
    """Absolute path of a stored archive (relative paths are under ``settings.archives_dir``)."""
    if not stored:
        raise PermanentFailure("the submission has no stored archive")
    path = Path(stored)
    return path if path.is_absolute() else settings.archives_dir / path


def selected_scenes(benchmark: Benchmark, submission: Submission) -> dict[int, str]:
    """Scene id -> split for the splits the submission covers (all test splits if none listed)."""
    wanted = list(submission.splits or []) or list(benchmark.splits)
    out: dict[int, str] = {}
    for split in wanted:
        for scene_id in benchmark.splits.get(split, []):
            out[int(scene_id)] = split
    return out


def _job(settings: Settings, session: Any, sub: Submission) -> Job:
    bench = session.get(Benchmark, sub.benchmark_id)
    return Job(
        submission_id=sub.id, run=sub.run, status=sub.status, camera=sub.camera,
        archive=archive_path(settings, sub.archive_path), root=bench.root, gt_sha256=bench.gt_sha256,
        manifest=dict(bench.manifest), views_per_scene=int(bench.views_per_scene),
        scenes=selected_scenes(bench, sub),
    )


def _current(session: Any, submission_id: int, run: int, statuses: set[str]) -> Submission | None:
    """The locked submission if it is still at ``run`` and in one of ``statuses``, else None."""
    sub = results.lock_submission(session, submission_id)
    if sub is None or sub.run != run or sub.status not in statuses:
        return None
    return sub


def fail(settings: Settings, submission_id: int, run: int, reason: str) -> bool:
    """Move a live run to ``failed`` with ``reason``; False if it was already terminal/superseded."""
    with session_scope(settings) as s:
        sub = results.lock_submission(s, submission_id)
        if sub is None or sub.run != run or sub.status in TERMINAL_STATUSES:
            return False
        transition(s, sub, "failed", reason[:2000])
        log.warning("submission %s run %s failed: %s", submission_id, run, reason)
    _drop_view_store(settings, submission_id, run)
    return True


def _drop_view_store(settings: Settings, submission_id: int, run: int | None = None) -> None:
    """Delete a run's view store (``run`` None: every store of the submission); the sweep
    removes whatever this misses."""
    try:
        view_store.remove(view_store.store_root(settings.archives_dir), submission_id, run)
    except OSError as exc:  # never fails a step: the sweep tries again
        log.warning("submission %s run %s: view store not removed: %s", submission_id, run, exc)


# --------------------------------------------------------------------------------------------
# prepare: validation
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Plan:
    """What ``prepare`` decided: scene tasks to send, and whether the run is ready to aggregate."""

    scenes: list[int]
    aggregate: bool = False


def _validation_reason(report: Any) -> str:
    """``validation failed: <every error kind with its count>`` (the validator's one-line summary)."""
    errors = list(getattr(report, "errors", []))
    total = sum(int(getattr(e, "count", 1) or 1) for e in errors)
    line = report.summary() if hasattr(report, "summary") else "; ".join(e.message for e in errors)
    return f"validation failed ({total} problem(s) in {len(errors)} kind(s)): {line}"[:2000]


def prepare(settings: Settings, submission_id: int, run: int, release: int | None = None) -> Plan:
    """Validate the stored archive (uploaded/validating) or plan the missing scenes (queued/running).

    Validation is an attempt like a scene's (lease, counted, taken back however it ends in
    Python): after ``settings.max_validation_crashes`` validations that killed their process the
    submission fails (:class:`SubmissionFailed`). ``release``: see :func:`score`.
    """
    attempt = Attempt(settings, submission_id, run, VALIDATION_STEP)

    def begin() -> Plan | Job | str:
        with session_scope(settings) as s:
            sub = _current(s, submission_id, run, {"uploaded", "validating", "queued", "running"})
            if release is not None:
                results.end_attempt(s, submission_id, run, release)
            if sub is None:
                return Plan([])
            if sub.status in ("queued", "running"):  # re-delivery or re-queue: only what is missing
                job = _job(settings, s, sub)
                done = results.scene_ids_done(s, submission_id, run)
                missing = [sid for sid in job.scene_ids if sid not in done]
                return Plan(missing, aggregate=not missing and sub.status == "running")
            if held_elsewhere(s, submission_id, run, VALIDATION_STEP, "validation"):
                return Plan([])
            crashes = results.attempts_unfinished(s, submission_id, run, VALIDATION_STEP)
            if crashes >= settings.max_validation_crashes:
                reason = _interrupted("validation was", crashes)
                transition(s, sub, "failed", reason)
                return reason
            if sub.status == "uploaded":
                transition(s, sub, "validating")
            try:
                job = _job(settings, s, sub)
            except PermanentFailure as exc:
                transition(s, sub, "failed", str(exc))
                return str(exc)
            attempt.begin(s)
            return job

    started = with_db_retry(settings, begin, f"submission {submission_id} run {run}: validation start")
    if isinstance(started, Plan):
        return started
    if isinstance(started, str):
        raise SubmissionFailed(started)
    job = started

    with attempt.running():
        report = _run_validator(settings, job)

        def write() -> Plan | str:
            with session_scope(settings) as s:
                sub = _current(s, submission_id, run, {"validating"})
                attempt.release_in(s)
                if sub is None:
                    return Plan([])
                sub.validation_report = json_safe(report.to_dict())
                if not report.ok:
                    reason = _validation_reason(report)
                    transition(s, sub, "failed", reason)
                    return reason
                probe = mostly_empty(sub.validation_report, sub.benchmark.detail_level, settings)
                if probe is not None:  # the rows were stored for scoring: they go with the run
                    transition(s, sub, "failed", probe)
                    _drop_view_store(settings, submission_id, run)
                    return probe
                sub.progress_total = len(job.scenes)
                sub.progress_done = results.count_scene_results(s, submission_id, run)
                transition(s, sub, "queued")
                return Plan(job.scene_ids)

        outcome = with_db_retry(settings, write, f"submission {submission_id} run {run}: validation result")
        attempt.released = True
    if isinstance(outcome, str):
        raise SubmissionFailed(outcome)
    return outcome


def _run_validator(settings: Settings, job: Job) -> Any:
    from evaluator.dataset import Manifest
    from evaluator.validate import validate_submission

    if not job.archive.is_file():
        raise PermanentFailure(f"stored archive not found on the server: {job.archive}")
    scenes = {sid: job.views_per_scene for sid in job.scene_ids}
    watchdog = _Watchdog(settings, job.submission_id, job.run, {"validating"})
    t0, c0 = time.perf_counter(), time.process_time()
    writer: view_store.ViewStoreWriter | None = None
    if settings.view_store_enabled:  # this run's store is (re)built now; earlier runs' are stale
        _drop_view_store(settings, job.submission_id)
        writer = view_store.ViewStoreWriter(view_store.store_root(settings.archives_dir), job.submission_id,
                                            job.run, job.archive)
    try:
        report = validate_submission(job.archive, camera=job.camera, scenes=scenes,
                                     max_rows=settings.max_rows_per_view, manifest=Manifest.from_dict(job.manifest),
                                     max_members=settings.max_archive_members,
                                     on_file=lambda _done, _total: watchdog.check(),
                                     on_rows=writer.add if writer is not None else None)
    except (Stop, *TRANSIENT_ERRORS):
        if writer is not None:
            writer.abort()
        raise
    except Exception as exc:  # the validator reports content problems; this is a broken file
        if writer is not None:
            writer.abort()
        raise PermanentFailure(f"archive could not be read: {type(exc).__name__}: {exc}") from exc
    except BaseException:  # a soft time limit, an interrupt: no store
        if writer is not None:
            writer.abort()
        raise
    if writer is not None:
        if report.ok:
            writer.commit()
        else:  # only rows of a submission that passed are ever stored
            writer.abort()
    log.info("submission %s run %s: validated %s file(s) in %.2f s (CPU %.2f s), view store %s", job.submission_id,
             job.run, report.counts.get("checked_files", 0), time.perf_counter() - t0, time.process_time() - c0,
             "off" if writer is None else (f"{writer.bytes / 1e6:.1f} MB" if report.ok and not writer.given_up
                                           else "not kept"))
    return report


# --------------------------------------------------------------------------------------------
# score: one scene
# --------------------------------------------------------------------------------------------

def _interrupted(what: str, crashes: int) -> str:
    return (f"{what} interrupted {crashes} times without finishing (the worker process was killed, "
            "ran out of memory or crashed); not retried")


def score(settings: Settings, submission_id: int, run: int, scene_id: int, release: int | None = None) -> bool:
    """Score one scene and upsert its row. Returns True when every scene of the run has a row.

    The attempt is recorded (committed, with a lease) before the scoring starts and taken back
    however the scoring ends in Python (in the same transaction as the result row on success);
    attempts left behind are worker deaths. At ``settings.max_scene_crashes`` of them the scene
    is not tried again: the submission fails with that reason (:class:`SubmissionFailed`).
    ``release`` is a step whose previous attempt ended but could not be recorded (a retry after
    a database hiccup): it is taken back first. A scene another live process is scoring
    (:func:`held_elsewhere`) is left to it: the duplicate message returns False at once.
    """
    attempt = Attempt(settings, submission_id, run, scene_id)

    def begin() -> tuple[Job, bool, str | None] | None:
        with session_scope(settings) as s:
            sub = _current(s, submission_id, run, {"queued", "running"})
            if release is not None:
                results.end_attempt(s, submission_id, run, release)
            if sub is None:
                return None
            job = _job(settings, s, sub)
            if scene_id not in job.scenes:
                return None
            already = scene_id in results.scene_ids_done(s, submission_id, run)
            if not already:
                if held_elsewhere(s, submission_id, run, scene_id, f"scene {scene_id}"):
                    return None
                crashes = results.attempts_unfinished(s, submission_id, run, scene_id)
                if crashes >= settings.max_scene_crashes:
                    reason = _interrupted(f"scene {scene_id}: scoring was", crashes)
                    transition(s, sub, "failed", reason)
                    log.error("submission %s run %s: %s", submission_id, run, reason)
                    return job, already, reason
                attempt.begin(s)
            if sub.status == "queued":
                transition(s, sub, "running")
            return job, already, None

    started = with_db_retry(settings, begin, f"submission {submission_id} run {run}: scene {scene_id} start")
    if started is None:
        return False
    job, already, failed = started
    if failed is not None:
        raise SubmissionFailed(failed)

    if not already:
        with attempt.running():
            res, metrics, breakdown = _score_scene(settings, job, scene_id)

            def write() -> bool:
                with session_scope(settings) as s:
                    sub = _current(s, submission_id, run, {"running"})
                    attempt.release_in(s)
                    if sub is None:
                        return False
                    results.upsert_scene_result(
                        s, submission_id=submission_id, run=run, scene_id=scene_id, split=job.scenes[scene_id],
                        evaluator_version=_evaluator_version(), res=res, metrics=metrics, breakdown=breakdown,
                    )
                    s.flush()
                    done = results.count_scene_results(s, submission_id, run)
                    sub.progress_done = done
                    return done >= len(job.scenes)

            complete = with_db_retry(settings, write, f"submission {submission_id} run {run}: scene {scene_id} result")
            attempt.released = True
            return complete

    with session_scope(settings) as s:
        return results.count_scene_results(s, submission_id, run) >= len(job.scenes)


def _end_scene_attempt(settings: Settings, submission_id: int, run: int, step: int) -> None:
    """Record the end of an attempt in its own transaction (retried in place on hiccups)."""
    def end() -> None:
        with session_scope(settings) as s:
            results.end_attempt(s, submission_id, run, step)

    with_db_retry(settings, end, f"submission {submission_id} run {run}: end of step {step}")


def _evaluator_version() -> str:
    import evaluator

    return str(getattr(evaluator, "__version__", "unknown"))


class _Watchdog:
    """Touches the heartbeat and raises :class:`Stop` if the run was cancelled, at most every few seconds."""

    def __init__(self, settings: Settings, submission_id: int, run: int,
                 statuses: frozenset[str] | set[str] = frozenset({"running"})) -> None:
        self.settings, self.submission_id, self.run, self.statuses = settings, submission_id, run, set(statuses)
        self.last = float("-inf")  # the first call checks at once
        self.every = min(HEARTBEAT_EVERY_S, settings.stuck_after_seconds / 4)

    def check(self) -> None:
        if time.monotonic() - self.last < self.every:
            return
        self.last = time.monotonic()
        try:
            with session_scope(self.settings) as s:
                current = _current(s, self.submission_id, self.run, self.statuses)
        except Exception as exc:  # a database hiccup must not abort the work
            if not is_transient(exc):
                raise
            log.warning("submission %s run %s: status check skipped: %s", self.submission_id, self.run,
                        str(exc).splitlines()[0][:200])
            return
        if current is None:
            raise Stop()


def _score_scene(settings: Settings, job: Job, scene_id: int) -> tuple[np.ndarray, dict[str, float], dict[str, Any]]:
    """Run the evaluator on one scene: res float64 (V, 50, 4), the 10 metrics, the breakdown."""
    from evaluator.aggregate import metrics as metrics_of
    from evaluator.scene import score_scene
    from evaluator.dataset import DatasetError
    from evaluator.submission import SubmissionError, open_submission, view_member

    try:
        gt = process_cache().scene(job.root, job.gt_sha256, scene_id, job.camera)
    except DatasetError as exc:
        raise PermanentFailure(f"scene {scene_id}: dataset file missing or unreadable on the server: {exc}") from exc
    except FileNotFoundError as exc:
        missing = exc.filename or str(exc)
        raise PermanentFailure(f"scene {scene_id}: dataset file missing on the server: {missing}") from exc
    except OSError as exc:
        raise PermanentFailure(f"scene {scene_id}: dataset could not be read: {type(exc).__name__}: {exc}") from exc

    watchdog = _Watchdog(settings, job.submission_id, job.run)
    result = None
    try:
        result = _score_from_store(settings, job, scene_id, gt, watchdog)
    except Stop:  # cancelled or superseded: this run's store is of no further use
        _drop_view_store(settings, job.submission_id, job.run)
        raise
    if result is None:  # no valid store: read the archive, as the validator did
        try:
            with open_submission(job.archive, max_rows=settings.max_rows_per_view,
                                 max_members=settings.max_archive_members) as reader:
                def suctions(view: int) -> np.ndarray:
                    watchdog.check()
                    return reader.load(view_member(scene_id, job.camera, view, job.scenes[scene_id]))

                result = score_scene(gt, suctions)
        except (SubmissionError, FileNotFoundError, KeyError) as exc:
            raise PermanentFailure(f"scene {scene_id}: submission file unreadable: {exc}") from exc
    res = np.asarray(result.res, dtype=np.float64)
    return res, {k: float(v) for k, v in metrics_of(res).items()}, json_safe(result.breakdown())


def _score_from_store(settings: Settings, job: Job, scene_id: int, gt: Any, watchdog: _Watchdog) -> Any:
    """``score_scene`` over the rows of this run's view store, or None when there is no valid
    store for the scene (or a view's bytes fail their checksum: the caller reads the archive)."""
    from evaluator.scene import score_scene

    if not settings.view_store_enabled:
        return None
    scene = view_store.open_scene(view_store.store_root(settings.archives_dir), job.submission_id, job.run,
                                  job.archive, scene_id)
    if scene is None:
        return None
    try:
        with scene:
            def suctions(view: int) -> np.ndarray:
                watchdog.check()
                return scene.load(view)

            return score_scene(gt, suctions)
    except (view_store.StoreCorrupt, OSError) as exc:
        log.warning("submission %s run %s: scene %s: view store unusable (%s); reading the archive",
                    job.submission_id, job.run, scene_id, exc)
        return None


# --------------------------------------------------------------------------------------------
# finish: aggregate
# --------------------------------------------------------------------------------------------

def finish(settings: Settings, submission_id: int, run: int, release: int | None = None) -> bool:
    """Aggregate a run whose scene rows are all present and mark it finished (idempotent).

    Aggregation is an attempt (``AGGREGATION_STEP``) with a lease like a scene's, so a worker
    that dies while aggregating is noticed by the sweep; after ``max_scene_crashes`` deaths the
    submission fails (:class:`SubmissionFailed`). ``release``: see :func:`score`.
    """
    attempt = Attempt(settings, submission_id, run, AGGREGATION_STEP)

    def begin() -> tuple[Job, list[SceneResult]] | str | None:
        with session_scope(settings) as s:
            sub = _current(s, submission_id, run, {"running"})
            if release is not None:
                results.end_attempt(s, submission_id, run, release)
            if sub is None:
                return None
            job = _job(settings, s, sub)
            rows = results.scene_results(s, submission_id, run)
            if {r.scene_id for r in rows} != set(job.scenes):
                return None
            if held_elsewhere(s, submission_id, run, AGGREGATION_STEP, "aggregation"):
                return None
            crashes = results.attempts_unfinished(s, submission_id, run, AGGREGATION_STEP)
            if crashes >= settings.max_scene_crashes:
                reason = _interrupted("aggregation was", crashes)
                transition(s, sub, "failed", reason)
                return reason
            attempt.begin(s)
            s.flush()
            s.expunge_all()
            return job, rows

    started = with_db_retry(settings, begin, f"submission {submission_id} run {run}: aggregation start")
    if started is None:
        return False
    if isinstance(started, str):
        raise SubmissionFailed(started)
    job, rows = started
    with attempt.running():
        return _aggregate(settings, attempt, job, rows)


def _aggregate(settings: Settings, attempt: Attempt, job: Job, rows: list[SceneResult]) -> bool:
    from evaluator.dataset import Manifest
    from evaluator.results import build_results

    submission_id, run = job.submission_id, job.run

    res = np.stack([results.decode_res(r.res) for r in rows])  # (S, V, 50, 4)
    outcome = build_results(
        res, [r.scene_id for r in rows], Manifest.from_dict(job.manifest), splits={r.scene_id: r.split for r in rows},
        camera=job.camera, n_boot=settings.bootstrap_samples, seed=0, gt_sha256=job.gt_sha256, run=run,
        breakdowns={r.scene_id: {"failures": (r.breakdown or {}).get("failures")} for r in rows},
        evaluator_version=_evaluator_version(),
    )

    def write() -> bool:
        with session_scope(settings) as s:
            sub = _current(s, submission_id, run, {"running"})
            attempt.release_in(s)
            if sub is None:
                return False
            for split, values in outcome.splits.items():
                results.upsert_split_result(s, submission_id=submission_id, run=run, split=split,
                                            evaluator_version=outcome.evaluator_version, **values.model_dump())
            sub.summary = outcome.brief()
            sub.evaluator_version = outcome.evaluator_version
            sub.protocol_id = outcome.protocol_id
            sub.gt_sha256 = job.gt_sha256
            sub.progress_done = len(rows)
            transition(s, sub, "finished")
            return True

    done = with_db_retry(settings, write, f"submission {submission_id} run {run}: aggregation result")
    attempt.released = True
    if done:  # finished: every scene is scored
        _drop_view_store(settings, submission_id, run)
    return done
