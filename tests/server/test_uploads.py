"""POST /api/v1/submissions: accepted shapes and every rejection (status, message, nothing left behind)."""

from __future__ import annotations

import pytest

from server.models import Submission, SubmissionEvent
from tests.server.helpers import (
    Env,
    fake_finish,
    make_settings,
    npz_bytes,
    seed,
    tar_archive,
    tar_with_special,
    zip_archive,
    zip_bomb,
    zip_symlink,
)


def assert_nothing_left(env: Env) -> None:
    assert env.submission_count() == 0
    assert env.stored_files() == []  # no archive and no temporary .part file
    assert env.enqueued == []


@pytest.mark.parametrize("kind", ["zip", "tar", "tar.gz"])
def test_multipart_upload_is_stored_hashed_and_enqueued(env: Env, kind: str) -> None:
    import hashlib

    data = {"zip": zip_archive, "tar": tar_archive, "tar.gz": lambda: tar_archive(gz=True)}[kind]()
    r = env.upload(data, description="d", paper_url="https://example.org/p", is_public="false")
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["status"] == "uploaded" and body["reused_from"] is None
    assert env.enqueued == [(body["id"], 1)]
    with env.session() as s:
        sub = s.get(Submission, body["id"])
        assert sub.sha256 == hashlib.sha256(data).hexdigest() and sub.size_bytes == len(data)
        assert sub.archive_path.endswith("." + kind) and not sub.is_public
        assert open(sub.archive_path, "rb").read() == data
        assert sub.progress_total == 4 and sub.splits == ["test_seen", "test_similar", "test_novel"]
        events = s.query(SubmissionEvent).filter_by(submission_id=sub.id).all()
        assert [(e.from_status, e.to_status) for e in events] == [(None, "uploaded")]
    assert [str(p.resolve()) for p in env.stored_files()] == [sub.archive_path]  # temp file renamed, none left


def test_raw_body_upload_with_query_metadata(env: Env) -> None:
    data = tar_archive(gz=True)
    r = env.client.post("/api/v1/submissions?benchmark=tiny&camera=kinect&method_name=Raw&splits=test_seen",
                        headers={**env.auth("alice"), "Content-Type": "application/gzip"}, content=data)
    assert r.status_code == 202, r.text
    sub = env.client.get(r.json()["url"], headers=env.auth("alice")).json()
    assert sub["camera"] == "kinect" and sub["splits"] == ["test_seen"] and sub["progress"]["total"] == 2


REJECTIONS = [
    # name, archive bytes factory, expected status, message fragment
    ("bad type", lambda: b"this is not an archive at all" * 10, 400, "unsupported archive type"),
    ("corrupt zip", lambda: b"PK\x03\x04" + b"\x00" * 100, 400, "corrupt zip"),
    ("bomb", zip_bomb, 413, "compression bomb"),
    ("traversal zip", lambda: zip_archive({"../evil.npz": npz_bytes(), "ok/a.npz": npz_bytes()}), 422, "'../evil.npz'"),
    ("traversal tar", lambda: tar_archive({"a/../../evil.npz": npz_bytes()}), 422, "'..' component"),
    ("absolute", lambda: tar_archive({"/etc/evil.npz": npz_bytes()}), 422, "absolute path"),
    ("symlink tar", lambda: tar_with_special("symlink"), 422, "1 symlink(s)"),
    ("symlink zip", zip_symlink, 422, "symlink(s) ('test_seen/scene_0100/realsense/suction/0001.npz')"),
    ("hardlink", lambda: tar_with_special("hardlink"), 422, "hard link"),
    ("device", lambda: tar_with_special("device"), 422, "device"),
    ("fifo", lambda: tar_with_special("fifo"), 422, "device/special"),
    ("empty", lambda: zip_archive({}), 422, "no files"),
]


@pytest.mark.parametrize("name,factory,status,fragment", REJECTIONS, ids=[r[0] for r in REJECTIONS])
def test_archive_rejections_leave_nothing_behind(env: Env, name: str, factory, status: int, fragment: str) -> None:  # type: ignore[no-untyped-def]
    r = env.upload(factory())
    assert r.status_code == status, r.text
    assert fragment in r.json()["detail"]
    assert_nothing_left(env)


def test_too_large_upload_is_413_while_streaming(database_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from server.main import create_app

    settings = make_settings(database_url, tmp_path, max_upload_bytes=10_000)
    tokens = seed(settings)
    app = create_app(settings, include_web=False)
    env = Env(settings, TestClient(app), tokens)
    app.state.enqueuer = lambda sid, run: env.enqueued.append((sid, run))
    big = zip_archive({f"m{i}.npz": npz_bytes(rows=200, seed=i) for i in range(4)})
    assert len(big) > 10_000
    r = env.upload(big)
    assert r.status_code == 413 and "limit of 10000 bytes" in r.json()["detail"]
    assert_nothing_left(env)
    # chunked raw body without Content-Length: still cut off while streaming
    r = env.client.post("/api/v1/submissions?benchmark=tiny&camera=realsense&method_name=x",
                        headers={**env.auth("alice"), "Content-Type": "application/zip"},
                        content=iter([big[i:i + 4096] for i in range(0, len(big), 4096)]))
    assert r.status_code == 413, r.text
    assert_nothing_left(env)


def test_member_count_and_uncompressed_limits(database_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from server.main import create_app

    settings = make_settings(database_url, tmp_path, max_archive_members=3, max_uncompressed_bytes=50_000)
    app = create_app(settings, include_web=False)
    env = Env(settings, TestClient(app), seed(settings))
    app.state.enqueuer = lambda sid, run: env.enqueued.append((sid, run))
    r = env.upload(zip_archive({f"f{i}.npz": npz_bytes() for i in range(5)}))
    assert r.status_code == 413 and "more than 3 files" in r.json()["detail"]
    r = env.upload(tar_archive({"a.npz": npz_bytes(rows=1000), "b.npz": npz_bytes(rows=1000)}))
    assert r.status_code == 413 and "more than 50000 bytes uncompressed" in r.json()["detail"]
    assert_nothing_left(env)


@pytest.mark.parametrize("fields,status,fragment", [
    ({"benchmark": "nope"}, 404, "benchmark 'nope' not found"),
    ({"camera": "webcam"}, 422, "camera 'webcam' is not one of realsense, kinect"),
    ({"method_name": ""}, 422, "missing required field(s): method_name"),
    ({"paper_url": "ftp://x"}, 422, "http:// or https://"),
    ({"splits": "train"}, 422, "unknown split(s) train"),
    ({"is_public": "maybe"}, 422, "is_public"),
])
def test_bad_metadata_is_rejected(env: Env, fields: dict, status: int, fragment: str) -> None:  # type: ignore[type-arg]
    r = env.upload(zip_archive(), **fields)
    assert r.status_code == status, r.text
    assert fragment in r.json()["detail"]
    assert_nothing_left(env)


def test_request_shape_errors(env: Env) -> None:
    r = env.client.post("/api/v1/submissions", headers=env.auth("alice"), data={"benchmark": "tiny"},
                        files={"other": ("x", b"123")})
    assert r.status_code == 400 and "missing the 'file' part" in r.json()["detail"]
    r = env.client.post("/api/v1/submissions", headers={**env.auth("alice"), "Content-Type": "text/plain"}, content=b"hi")
    assert r.status_code == 415 and "unsupported Content-Type" in r.json()["detail"]
    r = env.client.post("/api/v1/submissions", headers={**env.auth("alice"), "Content-Type": "multipart/form-data"},
                        content=b"--x\r\n")
    assert r.status_code == 400 and "boundary" in r.json()["detail"]
    r = env.client.post("/api/v1/submissions", data={"benchmark": "tiny"}, files={"file": ("a.zip", zip_archive())})
    assert r.status_code == 401
    assert_nothing_left(env)


def test_duplicate_of_own_live_submission_is_409(env: Env) -> None:
    data = zip_archive()
    first = env.upload(data).json()["id"]
    env.enqueued.clear()
    r = env.upload(data, method_name="again")
    assert r.status_code == 409 and f"already submitted as submission {first}" in r.json()["detail"]
    assert env.submission_count() == 1 and len(env.stored_files()) == 1 and env.enqueued == []


def test_identical_archive_reuses_finished_evaluation(env: Env) -> None:
    data = zip_archive()
    first = env.upload(data, who="alice").json()["id"]
    fake_finish(env.settings, first, ap=40.0)
    env.enqueued.clear()
    r = env.upload(data, who="bob", method_name="Bob's copy")
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["reused_from"] == first and body["status"] == "finished"
    assert f"reused the evaluation of submission {first}" in body["message"]
    assert env.enqueued == [] and len(env.stored_files()) == 1  # no second copy, no scoring
    sub = env.client.get(body["url"], headers=env.auth("bob")).json()
    assert sub["results"]["splits"]["all"]["metrics"]["AP"] == 40.0
    assert len(sub["results"]["scenes"]) == 4
    assert "reused the evaluation" in sub["status_reason"]
    # a different camera is a different evaluation
    r = env.upload(data, who="bob", camera="kinect")
    assert r.status_code == 202 and r.json()["reused_from"] is None


def test_daily_quota_429_says_when_it_resets_and_failed_count_too(database_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A failed submission is feedback too (the probing budget): it keeps its slot in the quota."""
    from fastapi.testclient import TestClient

    from server.db import session_scope
    from server.main import create_app
    from server.states import transition

    settings = make_settings(database_url, tmp_path, quota_per_day=2, max_in_flight=10)
    app = create_app(settings, include_web=False)
    env = Env(settings, TestClient(app), seed(settings))
    app.state.enqueuer = lambda sid, run: env.enqueued.append((sid, run))
    ids = [env.upload(zip_archive(seed=10 * i)).json()["id"] for i in range(2)]
    r = env.upload(zip_archive(seed=99))
    assert r.status_code == 429
    assert "daily quota of 2 submissions on benchmark 'tiny' reached" in r.json()["detail"]
    assert "resets at" in r.json()["detail"] and "T00:00:00Z" in r.json()["detail"]
    assert int(r.headers["Retry-After"]) > 0
    assert env.submission_count() == 2 and len(env.stored_files()) == 2
    with session_scope(settings) as s:  # a failed one keeps its slot
        transition(s, s.get(Submission, ids[0]), "failed", "validation failed: 3 errors")
    r = env.upload(zip_archive(seed=99))
    assert r.status_code == 429 and "failed ones count too" in r.json()["detail"]
    settings.quota_counts_failed = False  # the setting, read at every upload
    assert env.upload(zip_archive(seed=99)).status_code == 202
    # raw-body upload is refused before the body is read
    r = env.client.post("/api/v1/submissions?benchmark=tiny&camera=realsense&method_name=x",
                        headers={**env.auth("alice"), "Content-Type": "application/zip"}, content=zip_archive(seed=5))
    assert r.status_code == 429
    # other users and admins are unaffected
    assert env.upload(zip_archive(seed=7), who="bob").status_code == 202
    assert env.upload(zip_archive(seed=8), who="admin").status_code == 202


def test_in_flight_limit(database_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from server.main import create_app

    settings = make_settings(database_url, tmp_path, max_in_flight=1)
    app = create_app(settings, include_web=False)
    env = Env(settings, TestClient(app), seed(settings))
    app.state.enqueuer = lambda sid, run: None
    first = env.upload(zip_archive(seed=1)).json()["id"]
    r = env.upload(zip_archive(seed=2))
    assert r.status_code == 429 and "still being processed (limit 1 in flight)" in r.json()["detail"]
    fake_finish(settings, first, ap=10.0)
    assert env.upload(zip_archive(seed=2)).status_code == 202


def test_broker_down_fails_visibly(env: Env) -> None:
    def broken(_sid: int, _run: int) -> None:
        raise ConnectionError("broker unreachable")

    env.client.app.state.enqueuer = broken  # type: ignore[attr-defined]
    r = env.upload(zip_archive())
    assert r.status_code == 503 and "queue is unavailable" in r.json()["detail"]
    with env.session() as s:
        sub = s.query(Submission).one()
        assert sub.status == "failed" and "worker queue" in sub.status_reason


def test_upload_batches_reach_the_disk_by_size_or_by_time() -> None:
    """The body goes to the thread that writes it in pieces of ``WRITE_BATCH`` bytes, or sooner
    when the bytes held have waited ``max_delay``: a slow upload reaches the disk as it comes (a
    crawling 40 kB/s client would otherwise show nothing for 25 s)."""
    import asyncio

    from server.uploads import batched

    async def stream(chunks: list[bytes], pause: float):  # type: ignore[no-untyped-def]
        for c in chunks:
            await asyncio.sleep(pause)
            yield c

    async def collect(chunks: list[bytes], pause: float, size: int, delay: float) -> list[bytes]:
        return [p async for p in batched(stream(chunks, pause), size=size, max_delay=delay)]

    def run(coro):  # type: ignore[no-untyped-def]  # a loop of its own (another test may leave one running here)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(1) as ex:
            return ex.submit(asyncio.run, coro).result()

    fast = run(collect([b"a" * 10] * 10, 0.0, size=25, delay=60.0))
    assert [len(p) for p in fast] == [30, 30, 30, 10]  # by size; nothing lost
    slow = run(collect([b"b" * 10] * 6, 0.05, size=1 << 20, delay=0.12))
    assert b"".join(slow) == b"b" * 60
    assert len(slow) >= 2 and max(len(p) for p in slow) < 60  # by time, long before 1 MiB
