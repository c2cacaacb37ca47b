"""A second benchmark over part of a dataset publishes none of the first one's hidden scenes: only
the scenes a manifest lists as train are public; the 3-D view endpoint refuses every other scene;
the worker refuses to score a hidden scene for the 3-D view on its own (level ``full`` or an admin
requester, looked up in the database), whatever the queue asks; registration refuses the overlap
unless forced (and then says what it reveals). Real database, real tiny dataset, real scoring."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.db import session_scope
from server.models import User
from server.security import issue_token
from server.settings import Settings
from server.view_cache import OutcomeKey, read_cached, view_cache_dir


def _subset_folder(tiny: Path, out: Path, splits: dict[str, list[int]]) -> Path:
    """The tiny dataset's files under a new folder whose manifest lists only ``splits`` (same GT hash)."""
    out.mkdir(parents=True)
    for entry in tiny.iterdir():
        if entry.name != "benchmark.json" and not entry.name.startswith("."):
            os.symlink(entry, out / entry.name)
    manifest = json.loads((tiny / "benchmark.json").read_text())
    manifest["splits"] = splits
    (out / "benchmark.json").write_text(json.dumps(manifest))
    return out


def _insert_benchmark(settings: Settings, name: str, root: Path) -> None:
    """Benchmark ``name`` as a row, the way a database registered before the overlap check holds it."""
    from evaluator.dataset import load_manifest
    from server.models import Benchmark

    manifest = load_manifest(root)
    with session_scope(settings) as s:
        s.add(Benchmark(name=name, root=str(root), manifest=manifest.to_dict(), gt_sha256=manifest.gt_sha256,
                        cameras=list(manifest.cameras), views_per_scene=manifest.views_per_scene,
                        splits={k: v for k, v in manifest.splits.items() if k.startswith("test") and v},
                        detail_level="per_scene"))


@pytest.fixture
def site(database_url: str, tmp_path: Path, tiny_dataset: Path):  # type: ignore[no-untyped-def]
    from server.benchmarks import register_benchmark
    from server.main import create_app

    settings = Settings(data_dir=tmp_path / "var", database_url=database_url, broker_url="memory://")
    subset = _subset_folder(tiny_dataset, tmp_path / "subset", {"test_seen": [100]})
    tokens = {}
    with session_scope(settings) as s:
        full = register_benchmark(s, "tiny", tiny_dataset, detail_level="per_scene")
        manifest = json.loads((subset / "benchmark.json").read_text())
        manifest["gt_sha256"] = full.gt_sha256  # the issue's case: the same declared ground truth
        (subset / "benchmark.json").write_text(json.dumps(manifest))
        for name, admin in (("root", True), ("alice", False)):
            user = User(name=name, is_admin=admin)
            s.add(user)
            s.flush()
            tokens[name] = issue_token(s, user, settings)
    app = create_app(settings)
    sent: list[OutcomeKey] = []
    app.state.view_enqueuer = sent.append
    with TestClient(app) as client:
        yield settings, client, subset, tokens, sent


def test_a_second_benchmark_over_part_of_the_data_is_refused_unless_forced(site) -> None:  # type: ignore[no-untyped-def]
    from server.benchmarks import BenchmarkError, register_benchmark

    settings, client, subset, tokens, _sent = site
    with session_scope(settings) as s, pytest.raises(BenchmarkError) as refused:
        register_benchmark(s, "subset", subset)
    assert "would reveal hidden scenes" in str(refused.value) and "'tiny'" in str(refused.value)
    assert "100" in str(refused.value)
    admin = {"Authorization": f"Bearer {tokens['root']}"}
    r = client.post("/api/v1/admin/benchmarks", headers=admin, json={"name": "subset", "root": str(subset)})
    assert r.status_code == 409 and "would reveal hidden scenes" in r.json()["detail"]
    r = client.post("/api/v1/admin/benchmarks", headers=admin,
                    json={"name": "subset", "root": str(subset), "allow_overlap": True})
    assert r.status_code == 201, r.text
    audit = client.get("/api/v1/admin/audit", headers=admin, params={"action": "benchmark.register"}).json()
    assert any("hidden_overlaps" in (e["details"] or {}) for e in audit["items"])


def test_view3d_refuses_every_scene_but_the_manifests_train(site) -> None:  # type: ignore[no-untyped-def]
    settings, client, subset, tokens, sent = site
    _insert_benchmark(settings, "subset", subset)  # registered before the check, or forced: still nothing leaks
    alice = {"Authorization": f"Bearer {tokens['alice']}"}
    for headers in ({}, alice):
        for scene in (130, 160, 0, 100):  # not listed / not listed / not listed as train here / its test scene
            r = client.get(f"/web/api/view3d/subset/{scene}/realsense/0", headers=headers)
            assert r.status_code == 403, (scene, r.text)
        assert client.get("/web/api/view3d/tiny/130/realsense/0", headers=headers).status_code == 403
        r = client.get("/web/api/view3d/tiny/0/realsense/0", headers=headers)  # the manifest's train scene
        assert r.status_code == 200 and r.json()["split"] == "train"
    assert all(k.scene_id == 0 and k.requester is None for k in sent)
    r = client.get("/web/api/view3d/subset/130/realsense/0", headers={"Authorization": f"Bearer {tokens['root']}"})
    assert r.status_code == 200 and r.json()["split"] == "hidden"
    assert sent[-1].scene_id == 130 and sent[-1].requester is not None  # scored for that admin only


def test_the_worker_refuses_hidden_scenes_itself(site) -> None:  # type: ignore[no-untyped-def]
    from worker.view3d import compute_view_outcomes

    settings, _client, subset, _tokens, _sent = site
    _insert_benchmark(settings, "subset", subset)
    with session_scope(settings) as s:
        ids = {u.name: u.id for u in s.query(User)}
    cache = view_cache_dir(settings)
    refused = [OutcomeKey("subset", 130, "realsense", 0), OutcomeKey("subset", 0, "realsense", 0),
               OutcomeKey("subset", 100, "realsense", 0), OutcomeKey("tiny", 160, "realsense", 0)]
    for key in refused:  # as if the web layer had sent them
        assert compute_view_outcomes(settings, key.to_dict()) is None, key
        assert read_cached(cache, key) is None, key
    for key in (OutcomeKey("subset", 130, "realsense", 0, requester=ids["alice"]),  # not an admin
                OutcomeKey("subset", 130, "realsense", 0, requester=10**6)):  # nobody
        assert compute_view_outcomes(settings, key.to_dict()) is None, key
        assert read_cached(cache, key) is None, key
    for key in (OutcomeKey("tiny", 0, "realsense", 0), OutcomeKey("subset", 130, "realsense", 0, requester=ids["root"])):
        assert compute_view_outcomes(settings, key.to_dict()) is not None, key
        entry = read_cached(cache, key)
        assert entry is not None and entry["scored"] is not None and entry["scored"]["outcome"], key
    with session_scope(settings) as s:  # level full: the benchmark's own test scenes only
        from server.models import Benchmark

        s.query(Benchmark).filter_by(name="subset").one().detail_level = "full"
    assert compute_view_outcomes(settings, OutcomeKey("subset", 100, "realsense", 0).to_dict()) is not None
    assert compute_view_outcomes(settings, OutcomeKey("subset", 130, "realsense", 0).to_dict()) is None
