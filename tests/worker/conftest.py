"""Fixtures of the worker tests: real Redis, real worker processes, SQLite / PostgreSQL databases."""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.fixtures.services import service_env
from tests.worker import helpers

FAULT_WORKER = Path(__file__).with_name("fault_worker.py")


@pytest.fixture
def sqlite_url(_sqlite_template: Path, tmp_path: Path) -> Iterator[str]:
    """A fresh migrated SQLite database file for one test."""
    path = tmp_path / "suctionboard.db"
    shutil.copyfile(_sqlite_template, path)
    yield f"sqlite:///{path}"
    from server import db

    db.dispose_engines()


@dataclass
class Service:
    """Settings shared by the test process and its worker processes, plus helpers."""

    settings: Any
    env: dict[str, str]
    tmp: Path
    benchmark_id: int | None = None

    def submit(self, archive: Path, **kwargs: Any) -> int:
        """Create an uploaded submission and enqueue it through the server's real enqueuer."""
        from server.queue import enqueue_submission

        assert self.benchmark_id is not None
        sid = helpers.create_submission(self.settings, self.benchmark_id, archive, **kwargs)
        enqueue_submission(sid, 1, self.settings)
        return sid


def make_settings(tmp: Path, database_url: str, broker_url: str, **overrides: Any) -> tuple[Any, dict[str, str]]:
    from server.settings import Settings

    values: dict[str, Any] = {
        "data_dir": tmp / "var", "database_url": database_url, "broker_url": broker_url,
        "bootstrap_samples": 200, "stuck_after_seconds": 6, "reaper_interval": 1,
        "task_soft_time_limit": 120, "task_time_limit": 180,
    }
    values.update(overrides)
    (tmp / "var").mkdir(parents=True, exist_ok=True)
    settings = Settings(**values)
    env = service_env(values)
    env["SB_FAULT_DIR"] = str(tmp)
    return settings, env


@pytest.fixture
def service_factory(tmp_path: Path, tiny_dataset: Path) -> Callable[..., Service]:
    """``service_factory(database_url, broker_url, **settings)`` -> a :class:`Service` with the tiny benchmark."""

    def make(database_url: str, broker_url: str, **overrides: Any) -> Service:
        settings, env = make_settings(tmp_path, database_url, broker_url, **overrides)
        svc = Service(settings, env, tmp_path)
        svc.benchmark_id = helpers.register_benchmark(settings, tiny_dataset)
        return svc

    return make


@pytest.fixture(scope="session")
def tiny_zip_of(tiny_submission: Path, tmp_path_factory: pytest.TempPathFactory) -> Callable[[list[str]], Path]:
    """``tiny_zip_of(splits)``: a zip of the tiny submission restricted to those split folders."""
    out = tmp_path_factory.mktemp("split-archives")
    made: dict[tuple[str, ...], Path] = {}

    def get(splits: list[str]) -> Path:
        key = tuple(sorted(splits))
        if key not in made:
            made[key] = helpers.zip_dir(tiny_submission, out / ("-".join(key) + ".zip"), list(key))
        return made[key]

    return get


@pytest.fixture(scope="session")
def tiny_zip(tiny_submission: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return helpers.zip_dir(tiny_submission, tmp_path_factory.mktemp("archives") / "tiny-normal-std.zip")


@pytest.fixture(scope="session")
def reference_of(tiny_dataset: Path, tiny_submission: Path) -> Callable[..., dict[str, Any]]:
    """``reference_of(splits=None)``: ``evaluator.evaluate.evaluate`` on the same files (only the
    scenes of ``splits`` if given) — the numbers every service run must reproduce. Cached."""
    from evaluator.dataset import load_manifest

    manifest = load_manifest(tiny_dataset)
    splits_map = {k: [int(s) for s in v] for k, v in manifest.splits.items()}
    cache: dict[tuple[str, ...] | None, dict[str, Any]] = {}

    def get(splits: list[str] | None = None) -> dict[str, Any]:
        from evaluator.evaluate import evaluate

        key = tuple(sorted(splits)) if splits else None
        if key not in cache:
            scenes = sorted(s for k in key for s in splits_map[k]) if key else None
            ev = evaluate(tiny_dataset, tiny_submission, "realsense", scenes=scenes, workers=1, progress=False)
            cache[key] = {"summary": ev.summary, "scene_ids": [int(s) for s in ev.scene_ids], "res": ev.res,
                          "root": tiny_dataset, "splits": splits_map}
        return cache[key]

    return get


@pytest.fixture(scope="session")
def reference(reference_of: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """The reference numbers of the whole tiny submission (every test scene)."""
    return reference_of()
