"""Helpers for server tests: an app on a fresh database, users, a benchmark, archives, fake results.

``fake_finish`` plays the worker's role for server-only tests (writes split/scene results and
moves the submission through its states with ``server.states.transition``).
"""

from __future__ import annotations

import io
import tarfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from evaluator.protocol import METRIC_NAMES, PROTOCOL_ID
from evaluator.results import Results, SplitResults
from server.db import session_scope
from server.main import create_app
from server.models import Benchmark, SceneResult, SplitResult, Submission, User
from server.security import issue_token
from server.settings import Settings
from server.states import transition

BENCH = "tiny"
SPLITS = {"test_seen": [100, 101], "test_similar": [130], "test_novel": [160]}


@dataclass
class Env:
    settings: Settings
    client: TestClient
    tokens: dict[str, str]
    enqueued: list[tuple[int, int]] = field(default_factory=list)

    def auth(self, who: str | None) -> dict[str, str]:
        return {} if who is None else {"Authorization": f"Bearer {self.tokens[who]}"}

    def session(self):  # type: ignore[no-untyped-def]
        return session_scope(self.settings)

    def stored_files(self) -> list[Path]:
        root = self.settings.archives_dir
        return sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []

    def submission_count(self) -> int:
        with self.session() as s:
            return s.query(Submission).count()

    def upload(self, data: bytes, who: str = "alice", filename: str = "sub.zip", **fields: Any):  # type: ignore[no-untyped-def]
        form = {"benchmark": BENCH, "camera": "realsense", "method_name": "Method A", **fields}
        form = {k: str(v) for k, v in form.items() if v is not None}
        return self.client.post("/api/v1/submissions", headers=self.auth(who), data=form,
                                files={"file": (filename, data, "application/octet-stream")})


def make_settings(database_url: str, tmp_path: Path, **overrides: Any) -> Settings:
    overrides.setdefault("leaderboard_cache_seconds", 0.0)  # always re-validate (tests write "as the worker")
    return Settings(data_dir=tmp_path / "var", database_url=database_url, broker_url="memory://", **overrides)


def seed(settings: Settings, detail_level: str = "per_scene") -> dict[str, str]:
    """Users admin/alice/bob with tokens and the benchmark ``tiny``; returns name -> token."""
    tokens = {}
    with session_scope(settings) as s:
        for name, admin in (("admin", True), ("alice", False), ("bob", False)):
            u = User(name=name, is_admin=admin)
            s.add(u)
            s.flush()
            tokens[name] = issue_token(s, u, settings)
        s.add(Benchmark(
            name=BENCH, root="/nonexistent/tiny", manifest={"name": BENCH, "protocol": PROTOCOL_ID},
            gt_sha256="ab" * 32, cameras=["realsense", "kinect"], splits=SPLITS, views_per_scene=2,
            detail_level=detail_level,
        ))
    return tokens


@pytest.fixture
def env(database_url: str, tmp_path: Path) -> Iterator[Env]:
    settings = make_settings(database_url, tmp_path)
    tokens = seed(settings)
    app = create_app(settings, include_web=False)
    e = Env(settings, TestClient(app), tokens)
    app.state.enqueuer = lambda sid, run: e.enqueued.append((sid, run))
    with e.client:
        yield e


# ----------------------------------------------------------------------------- archives
def npz_bytes(rows: int = 8, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    arr = rng.random((rows, 7)).astype(np.float32)
    buf = io.BytesIO()
    np.savez(buf, arr_0=arr)
    return buf.getvalue()


def member_names(camera: str = "realsense") -> list[str]:
    names = []
    for split, scenes in SPLITS.items():
        for scene in scenes:
            for view in range(2):
                names.append(f"{split}/scene_{scene:04d}/{camera}/suction/{view:04d}.npz")
    return names


def zip_archive(members: dict[str, bytes] | None = None, seed: int = 0) -> bytes:
    members = members if members is not None else {n: npz_bytes(seed=seed + i) for i, n in enumerate(member_names())}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def tar_archive(members: dict[str, bytes] | None = None, gz: bool = False, seed: int = 0) -> bytes:
    members = members if members is not None else {n: npz_bytes(seed=seed + i) for i, n in enumerate(member_names())}
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gz else "w") as tf:
        for name, data in members.items():
            ti = tarfile.TarInfo(name)
            ti.size = len(data)
            tf.addfile(ti, io.BytesIO(data))
    return buf.getvalue()


def tar_with_special(kind: str) -> bytes:
    """A tar with one good member plus a symlink / hard link / device / fifo member."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tf:
        good = npz_bytes()
        ti = tarfile.TarInfo("test_seen/scene_0100/realsense/suction/0000.npz")
        ti.size = len(good)
        tf.addfile(ti, io.BytesIO(good))
        sp = tarfile.TarInfo("test_seen/scene_0100/realsense/suction/0001.npz")
        sp.type = {"symlink": tarfile.SYMTYPE, "hardlink": tarfile.LNKTYPE, "device": tarfile.CHRTYPE,
                   "fifo": tarfile.FIFOTYPE}[kind]
        if kind in ("symlink", "hardlink"):
            sp.linkname = "/etc/passwd"
        tf.addfile(sp)
    return buf.getvalue()


def zip_symlink() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("test_seen/scene_0100/realsense/suction/0000.npz", npz_bytes())
        zi = zipfile.ZipInfo("test_seen/scene_0100/realsense/suction/0001.npz")
        zi.external_attr = (0o120777 << 16)
        zf.writestr(zi, "/etc/passwd")
    return buf.getvalue()


def zip_bomb(size: int = 64 * 1024 * 1024) -> bytes:
    """~64 MiB of zeros deflated to ~64 KiB (ratio ~1000)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        with zf.open("test_seen/scene_0100/realsense/suction/0000.npz", "w", force_zip64=True) as fh:
            chunk = bytes(1024 * 1024)
            for _ in range(size // len(chunk)):
                fh.write(chunk)
    return buf.getvalue()


# ----------------------------------------------------------------------------- fake worker
def fake_metrics(ap: float) -> dict[str, float]:
    return {name: ap - i * 0.5 for i, name in enumerate(METRIC_NAMES)}


def fake_finish(settings: Settings, submission_id: int, ap: float, evaluator_version: str = "0.1.0") -> None:
    """Simulate the worker: validating -> queued -> running -> results -> finished."""
    with session_scope(settings) as s:
        sub = s.get(Submission, submission_id)
        assert sub is not None
        for to in ("validating", "queued", "running"):
            if sub.status != to:
                transition(s, sub, to)
        buf = io.BytesIO()
        np.save(buf, np.full((2, 50, 4), ap / 100.0))
        for split, scenes in SPLITS.items():
            for scene in scenes:
                s.add(SceneResult(submission_id=sub.id, run=sub.run, scene_id=scene, split=split,
                                  evaluator_version=evaluator_version, res=buf.getvalue(), metrics=fake_metrics(ap),
                                  breakdown={"failures": {"collided": 1, "seal_failed": 2, "wrench_failed": 0,
                                                          "below_threshold": 3, "success": 4}}))
        for split in ("all", *SPLITS):
            s.add(SplitResult(submission_id=sub.id, run=sub.run, split=split, evaluator_version=evaluator_version,
                              metrics=fake_metrics(ap), ci={k: [ap - 1, ap + 1] for k in METRIC_NAMES},
                              curve=[[ap / 100.0] * 4] * 50, failures={"success": 4}, n_scenes=4))
        sub.evaluator_version = evaluator_version
        sub.protocol_id = PROTOCOL_ID
        sub.progress_done = sub.progress_total
        sub.summary = Results(
            evaluator_version=evaluator_version, camera=sub.camera, run=sub.run,
            splits={k: SplitResults(metrics=fake_metrics(ap), n_scenes=len(SPLITS.get(k, ())) or 4)
                    for k in ("all", *SPLITS)},
        ).brief()
        transition(s, sub, "finished")
