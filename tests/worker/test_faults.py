"""Faults with real processes: SIGKILLed workers at several points, a Redis restart, a database
write failing once, a corrupt archive and a dataset file missing on the server.

Faults are injected by ``fault_worker.py`` (a launcher that patches the worker before Celery
forks). A whole-worker SIGKILL leaves its message unacknowledged in Redis; the restarted worker's
reaper (stuck after 6 s here) re-queues it, and the idempotent steps finish the run.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import time
import zipfile
from pathlib import Path

import pytest

from tests.fixtures.services import wait_for
from tests.worker import helpers
from tests.worker.checks import assert_finished_like_reference
from tests.worker.conftest import FAULT_WORKER

pytestmark = pytest.mark.e2e

TIMEOUT = 120
ONE_SPLIT = ["test_seen"]
TWO_SPLITS = ["test_seen", "test_novel"]


def _terminal(settings, sid: int, timeout: float = TIMEOUT) -> dict:  # type: ignore[no-untyped-def]
    return wait_for(lambda: (st := helpers.state(settings, sid))["status"] in ("finished", "failed", "cancelled") and st,
                    timeout, 0.3, f"submission {sid} to end")


def _wait_hanging(tmp: Path, fault: str, timeout: float = 60) -> None:
    wait_for(lambda: (tmp / f"{fault}.hanging").exists(), timeout, 0.1, f"fault {fault} to fire")


def test_sigkill_at_several_points_then_restart(sqlite_url: str, redis_url: str, service_factory,  # type: ignore[no-untyped-def]
                                                worker_factory, tiny_zip: Path, reference) -> None:
    svc = service_factory(sqlite_url, redis_url, stuck_after_seconds=3)
    env = {**svc.env, "SB_FAULTS": "hang:validate:60,hang:score:60,hang:finish:60"}
    sid = svc.submit(tiny_zip)
    seen: list[dict] = []
    for fault in ("hang-validate", "hang-score", "hang-finish"):
        worker = worker_factory(env, concurrency=1, beat=True, launcher=FAULT_WORKER)
        _wait_hanging(svc.tmp, fault)
        seen.append(helpers.state(svc.settings, sid))
        worker.kill()  # SIGKILL main process + pool + beat
    assert [s["status"] for s in seen] == ["validating", "running", "running"]
    assert seen[2]["scene_rows"] == len(reference["scene_ids"])  # killed while aggregating
    worker_factory(env, concurrency=1, beat=True, launcher=FAULT_WORKER)
    st = _terminal(svc.settings, sid)
    assert st["status"] == "finished", st
    assert_finished_like_reference(svc.settings, sid, reference)
    reasons = [e[2] or "" for e in helpers.events(svc.settings, sid)]
    assert any(r.startswith("reaper: re-queued") for r in reasons)


def test_sigkill_at_random_moments(sqlite_url: str, redis_url: str, service_factory, worker_factory,  # type: ignore[no-untyped-def]
                                  tiny_zip_of, reference_of) -> None:
    """Two SIGKILLs at random moments (seed printed; set SB_KILL_SEED to replay), then a clean worker."""
    seed = int(os.environ.get("SB_KILL_SEED", time.time_ns() % 100_000))
    print(f"SB_KILL_SEED={seed}")
    rng = random.Random(seed)
    reference = reference_of(TWO_SPLITS)
    svc = service_factory(sqlite_url, redis_url, stuck_after_seconds=3)
    sid = svc.submit(tiny_zip_of(TWO_SPLITS), splits=TWO_SPLITS)
    for _ in range(2):
        worker = worker_factory(svc.env, concurrency=2, beat=True)
        time.sleep(rng.uniform(0.0, 4.0))
        worker.kill()
    worker_factory(svc.env, concurrency=1, beat=True)
    st = _terminal(svc.settings, sid)
    assert st["status"] == "finished", (seed, st)
    assert_finished_like_reference(svc.settings, sid, reference)


def test_sigkill_of_a_pool_process_is_redelivered(sqlite_url: str, redis_url: str, service_factory,  # type: ignore[no-untyped-def]
                                                  worker_factory, tiny_zip_of, reference_of) -> None:
    reference = reference_of(TWO_SPLITS)
    svc = service_factory(sqlite_url, redis_url, stuck_after_seconds=600)  # no reaper help: acks_late does it
    env = {**svc.env, "SB_FAULTS": "hang:score:60"}
    worker = worker_factory(env, concurrency=1, launcher=FAULT_WORKER)
    sid = svc.submit(tiny_zip_of(TWO_SPLITS), splits=TWO_SPLITS)
    _wait_hanging(svc.tmp, "hang-score")
    child = int((svc.tmp / "hang-score.hanging").read_text())
    assert child in worker.children()
    os.kill(child, signal.SIGKILL)
    st = _terminal(svc.settings, sid)
    assert st["status"] == "finished", st
    assert_finished_like_reference(svc.settings, sid, reference)
    assert "WorkerLostError" in worker.log_text() or "Worker exited prematurely" in worker.log_text()


def test_scene_that_kills_its_worker_every_time_fails_the_submission(sqlite_url: str, redis_url: str,  # type: ignore[no-untyped-def]
                                                                     service_factory, worker_factory, tiny_zip_of,
                                                                     reference_of) -> None:
    """A poison scene: every attempt kills the pool process. acks_late re-delivers it; after
    ``max_scene_crashes`` deaths the submission fails with the reason instead of looping."""
    reference = reference_of(ONE_SPLIT)
    victim = reference["scene_ids"][0]
    svc = service_factory(sqlite_url, redis_url, stuck_after_seconds=600, max_scene_crashes=2)
    env = {**svc.env, "SB_FAULTS": f"crash:score:{victim}"}
    worker = worker_factory(env, concurrency=1, launcher=FAULT_WORKER)
    sid = svc.submit(tiny_zip_of(ONE_SPLIT), splits=ONE_SPLIT)
    st = _terminal(svc.settings, sid)
    assert st["status"] == "failed", st
    assert f"scene {victim}: scoring was interrupted 2 times" in st["reason"], st
    crashes = list(svc.tmp.glob("crash-score.*.crashed"))
    assert len(crashes) == 2  # tried exactly twice, then never again
    assert victim not in [scene for _, scene in helpers.scene_rows(svc.settings, sid)]
    assert worker.alive()  # the worker itself survives and serves the next submission


def test_redis_restart_mid_run(sqlite_url: str, redis_url: str, redis_server, service_factory,  # type: ignore[no-untyped-def]
                               worker_factory, tiny_zip_of, reference_of) -> None:
    reference = reference_of(TWO_SPLITS)
    svc = service_factory(sqlite_url, redis_url)
    env = {**svc.env, "SB_FAULTS": "hang:score:5"}
    worker_factory(env, concurrency=1, beat=True, launcher=FAULT_WORKER)
    sid = svc.submit(tiny_zip_of(TWO_SPLITS), splits=TWO_SPLITS)
    _wait_hanging(svc.tmp, "hang-score")
    redis_server.restart(down_seconds=1.0)
    st = _terminal(svc.settings, sid)
    assert st["status"] == "finished", st
    assert_finished_like_reference(svc.settings, sid, reference)


def test_database_write_failing_once_is_retried(sqlite_url: str, redis_url: str, service_factory,  # type: ignore[no-untyped-def]
                                                worker_factory, tiny_zip_of, reference_of) -> None:
    reference = reference_of(ONE_SPLIT)
    svc = service_factory(sqlite_url, redis_url)
    env = {**svc.env, "SB_FAULTS": "fail:upsert_scene_result"}
    worker = worker_factory(env, concurrency=1, launcher=FAULT_WORKER)
    sid = svc.submit(tiny_zip_of(ONE_SPLIT), splits=ONE_SPLIT)
    st = _terminal(svc.settings, sid)
    assert (svc.tmp / "fail-upsert_scene_result.fired").exists()
    assert st["status"] == "finished", st
    assert_finished_like_reference(svc.settings, sid, reference)
    assert "transient database error, retrying" in worker.log_text()  # retried in place, result kept
    assert helpers_open_attempts(svc.settings, sid) == 0  # the hiccup is not a crash


def _dataset_missing_a_file(src: Path, dest: Path, scene_id: int) -> tuple[Path, Path]:
    """A symlinked copy of ``src`` without the dense point cloud of one object of ``scene_id``."""
    from evaluator.dataset import read_annotation_xml

    shutil.copytree(src, dest, symlinks=True, copy_function=os.symlink)
    obj_ids, _ = read_annotation_xml(dest / "scenes" / f"scene_{scene_id:04d}" / "realsense" / "annotations" / "0000.xml")
    victim = dest / "dense_point_clouds" / f"{obj_ids[0]:03d}.npz"
    victim.unlink()
    return dest, victim


def test_corrupt_archive_and_missing_dataset_file_fail_clearly(sqlite_url: str, redis_url: str,  # type: ignore[no-untyped-def]
                                                               service_factory, worker_factory, tiny_zip: Path, tiny_zip_of,
                                                               tiny_dataset: Path, tmp_path: Path) -> None:
    svc = service_factory(sqlite_url, redis_url)
    worker_factory(svc.env, concurrency=1)
    # 1. an archive whose bytes are damaged after the upload checks (truncated zip)
    corrupt = tmp_path / "corrupt.zip"
    data = tiny_zip.read_bytes()
    corrupt.write_bytes(data[: len(data) // 2])
    bad_archive = svc.submit(corrupt, splits=ONE_SPLIT)
    # 2. a dataset on the server that lost one object's dense point cloud
    from evaluator.dataset import load_manifest

    scene_id = load_manifest(tiny_dataset).splits[ONE_SPLIT[0]][0]
    root, victim = _dataset_missing_a_file(tiny_dataset, tmp_path / "broken-dataset", scene_id)
    # a damaged copy of the same data (same declared ground truth): registered knowingly
    svc.benchmark_id = helpers.register_benchmark(svc.settings, root, name="broken", allow_overlap=True)
    bad_dataset = svc.submit(tiny_zip_of(ONE_SPLIT), splits=ONE_SPLIT)

    st = _terminal(svc.settings, bad_archive)
    assert st["status"] == "failed", st
    assert "archive" in st["reason"] or "validation failed" in st["reason"], st["reason"]
    st = _terminal(svc.settings, bad_dataset)
    assert st["status"] == "failed", st
    assert "dataset" in st["reason"] and victim.name in st["reason"], st["reason"]
    assert zipfile.is_zipfile(tiny_zip)


def helpers_open_attempts(settings, sid: int) -> int:  # type: ignore[no-untyped-def]
    from sqlalchemy import func, select

    from server.db import session_scope
    from server.models import SceneAttempt

    with session_scope(settings) as s:
        return int(s.execute(select(func.coalesce(func.sum(SceneAttempt.unfinished), 0))
                             .where(SceneAttempt.submission_id == sid)).scalar_one())
