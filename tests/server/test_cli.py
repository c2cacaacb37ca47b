"""``suctionboard db upgrade / admin create-user / admin token / admin add-benchmark`` (in-process)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.settings import get_settings
from suctionboard.cli import main


@pytest.fixture
def cli_env(empty_database_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    monkeypatch.setenv("SUCTIONBOARD_DATABASE_URL", empty_database_url)
    monkeypatch.setenv("SUCTIONBOARD_DATA_DIR", str(tmp_path / "var"))
    get_settings.cache_clear()
    yield empty_database_url
    get_settings.cache_clear()


def _dataset(tmp_path: Path, with_hash: bool) -> Path:
    root = tmp_path / "ds"
    (root / "models" / "000").mkdir(parents=True)
    (root / "models" / "000" / "nontextured.ply").write_text("ply\n")
    manifest = {"name": "tiny", "version": "1", "cameras": ["realsense"], "views_per_scene": 3,
                "splits": {"train": [0], "test_seen": [100, 101], "test_novel": [160]}}
    if with_hash:
        manifest["gt_sha256"] = "cd" * 32
    (root / "benchmark.json").write_text(json.dumps(manifest))
    return root


def test_admin_workflow(cli_env: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fastapi.testclient import TestClient

    from evaluator.dataset import ground_truth_sha256, load_manifest
    from server.main import create_app

    assert main(["db", "upgrade"]) == 0
    assert main(["admin", "create-user", "root", "--admin"]) == 0
    token = capsys.readouterr().out.strip().splitlines()[-1]
    assert token.startswith("sb_") and " " not in token
    assert main(["admin", "create-user", "root"]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["admin", "token", "root"]) == 0
    token2 = capsys.readouterr().out.strip().splitlines()[-1]
    assert token2 != token
    assert main(["admin", "token", "ghost"]) == 1

    ds = _dataset(tmp_path, with_hash=False)
    assert main(["admin", "add-benchmark", "--name", "tiny", "--root", str(ds), "--detail-level", "full"]) == 0
    out = capsys.readouterr().out
    assert "test_seen 2 scenes" in out and "train" not in out
    assert main(["admin", "add-benchmark", "--name", "tiny", "--root", str(ds)]) == 1
    assert main(["admin", "add-benchmark", "--name", "t2", "--root", str(tmp_path / "missing")]) == 1
    hashed = _dataset(tmp_path / "h", with_hash=True)
    assert main(["admin", "add-benchmark", "--name", "t3", "--root", str(hashed)]) == 0

    client = TestClient(create_app(get_settings(), include_web=False))
    for t in (token, token2):
        me = client.get("/api/v1/me", headers={"Authorization": f"Bearer {t}"}).json()
        assert me["name"] == "root" and me["is_admin"] is True
    b = client.get("/api/v1/benchmarks/tiny").json()
    assert b["splits"] == {"test_seen": [100, 101], "test_novel": [160]} and b["detail_level"] == "full"
    assert b["gt_sha256"] == ground_truth_sha256(ds, load_manifest(ds)) and b["views_per_scene"] == 3
    assert client.get("/api/v1/benchmarks/t3").json()["gt_sha256"] == "cd" * 32


def test_serve_is_registered() -> None:
    from suctionboard.cli import build_parser

    args = build_parser().parse_args(["serve", "--port", "8123", "--workers", "2"])
    assert (args.host, args.port, args.workers) == ("127.0.0.1", 8123, 2)


def test_bootstrap_is_the_one_idempotent_start(cli_env: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``admin bootstrap`` (what ``suctionboard up`` runs) on an EMPTY database: migrates, creates the
    admin once, mints a working token per run (replacing the previous run's), registers the
    benchmark once; the seeding's call (no admin, benchmark only) is then a no-op."""
    from fastapi.testclient import TestClient
    from sqlalchemy import func, select

    from server.bootstrap import bootstrap
    from server.db import session_scope
    from server.main import create_app
    from server.models import Benchmark, User

    ds = _dataset(tmp_path, with_hash=True)
    assert main(["admin", "bootstrap", "--benchmark", "tiny", "--root", str(ds)]) == 0
    first = capsys.readouterr().out.strip().splitlines()
    assert "admin 'admin': created" in first and "benchmark 'tiny': registered" in first
    assert main(["admin", "bootstrap", "--benchmark", "tiny", "--root", str(ds)]) == 0
    second = capsys.readouterr().out.strip().splitlines()
    assert "admin 'admin': exists" in second and "benchmark 'tiny': registered already" in second
    assert first[-1].startswith("sb_") and second[-1].startswith("sb_") and first[-1] != second[-1]
    done = bootstrap(get_settings(), admin=None, benchmark="tiny", root=ds, migrate=False)
    assert done.token is None and not done.benchmark_created
    with session_scope(get_settings()) as s:
        assert s.scalar(select(func.count(User.id))) == 1
        assert s.scalar(select(func.count(Benchmark.id))) == 1
    client = TestClient(create_app(get_settings(), include_web=False))
    me = client.get("/api/v1/me", headers={"Authorization": f"Bearer {second[-1]}"}).json()
    assert me["name"] == "admin" and me["is_admin"] is True
    assert client.get("/api/v1/me", headers={"Authorization": f"Bearer {first[-1]}"}).status_code == 401  # replaced
    assert main(["admin", "bootstrap", "--benchmark", "t2"]) == 1  # --root missing
    assert main(["admin", "bootstrap", "--benchmark", "t2", "--root", str(tmp_path / "missing")]) == 1


def test_add_benchmark_build_index(cli_env: str, golden_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    """``--build-index`` builds the scorer's index cache at registration (every object and every
    test scene's poses); without it nothing is built."""
    from evaluator import index_cache
    from tests.golden import store

    case = next(c for c in store.cases() if c.case == "tiny" and c.name == "clean")
    ds, _sub = store.renumbered_view_subset(golden_dir, case, tmp_path / "in")
    monkeypatch.setenv(index_cache.ENV, str(tmp_path / "ic"))
    assert main(["db", "upgrade"]) == 0
    assert main(["admin", "add-benchmark", "--name", "plain", "--root", str(ds)]) == 0
    assert not (tmp_path / "ic").exists() or not any((tmp_path / "ic").iterdir())
    assert main(["admin", "add-benchmark", "--name", "g", "--root", str(ds), "--build-index"]) == 0
    out = capsys.readouterr().out
    assert f"index cache {tmp_path / 'ic'}" in out and "unreadable" not in out
    names = [p.name for p in (tmp_path / "ic").iterdir()]
    assert any(n.startswith("object-") for n in names) and any(n.startswith("scene-") for n in names)
