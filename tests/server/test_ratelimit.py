"""Unit tests of ``server.ratelimit``: moving windows, Retry-After, empty windows dropped, the key
cap of the memory storage, and the Redis storage shared by two limiters (as by two processes)."""

from __future__ import annotations

import time

import pytest

from server import ratelimit
from server.ratelimit import BoundedMemoryStorage, Limit, Limiter, ServiceLimits
from server.settings import Settings


def test_moving_window_counts_hits_and_says_when_to_retry() -> None:
    rl, limit = Limiter(), Limit("t", 3, 60)
    assert [rl.hit(limit, "k") for _ in range(3)] == [0, 0, 0]
    wait = rl.hit(limit, "k")
    assert 59 <= wait <= 60
    assert rl.count(limit, "k") == 3  # a refused hit is not counted
    assert rl.check(limit, "other") == 0 and rl.count(limit, "other") == 0  # check() counts nothing
    assert rl.hit(limit, "k", "sub") == 0  # several ids form one key
    rl.clear(limit, "k")
    assert rl.hit(limit, "k") == 0


def test_window_moves() -> None:
    rl, limit = Limiter(), Limit("t", 2, 1)
    assert rl.hit(limit, "k") == 0 and rl.hit(limit, "k") == 0 and rl.hit(limit, "k") == 1
    time.sleep(1.1)
    assert rl.hit(limit, "k") == 0


def test_empty_windows_are_dropped(monkeypatch: pytest.MonkeyPatch) -> None:
    rl, limit = Limiter(), Limit("t", 5, 1)
    for i in range(1000):
        rl.hit(limit, f"name-{i}")
    assert rl.keys() == 1000
    time.sleep(1.1)
    monkeypatch.setattr(ratelimit, "SWEEP_SECONDS", 0.0)
    rl.hit(limit, "one-more")  # a hit sweeps (at most every SWEEP_SECONDS)
    assert rl.keys() == 1


def test_key_cap_holds_and_refuses_new_keys_not_known_ones() -> None:
    # a window no loop below outlasts, however loaded the machine: nothing expires during the spray
    rl, limit = Limiter(max_keys=100), Limit("t", 5, 600)
    for i in range(100):
        assert rl.hit(limit, f"name-{i}") == 0
    assert rl.hit(limit, "newcomer") == 600  # refused for a window: counters are neither evicted nor reset
    assert rl.hit(limit, "name-7") == 0  # a key it holds still counts
    for i in range(30_000):
        assert rl.hit(limit, f"spray-{i}") > 0
    assert rl.keys() == 100
    assert isinstance(rl.storage, BoundedMemoryStorage) and rl.storage.full == 30_001


def test_expired_windows_make_room_at_the_key_cap() -> None:
    rl, limit = Limiter(max_keys=100), Limit("t", 5, 1)
    for i in range(100):
        assert rl.hit(limit, f"name-{i}") == 0
    time.sleep(1.1)
    assert rl.hit(limit, "newcomer") == 0  # the cap sweeps the expired windows before refusing
    assert rl.keys() == 1


def test_service_limits_come_from_settings() -> None:
    s = Settings(database_url="sqlite://", broker_url="memory://", login_attempts_per_account=4,
                 rate_limit_window_seconds=120, view3d_user_per_minute=7)
    limits = ServiceLimits.from_settings(s)
    assert limits.login_pair == Limit("login-name-ip", 4, 120)
    assert limits.view3d_user == Limit("view3d-user", 7, 60)
    assert len({f.scope for f in vars(limits).values()}) == len(vars(limits))  # no two share keys


def test_redis_storage_is_shared_between_limiters(redis_url: str) -> None:
    one, two, limit = Limiter(redis_url), Limiter(redis_url), Limit("shared", 3, 60)
    assert [one.hit(limit, "k"), two.hit(limit, "k"), one.hit(limit, "k")] == [0, 0, 0]
    assert 1 <= two.hit(limit, "k") <= 60
    assert one.keys() is None  # Redis expires its own keys
    two.clear(limit, "k")
    assert one.hit(limit, "k") == 0


def test_the_3d_view_uses_the_apps_limiter(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The web pages' 3-D view counts on the same limiter as log-ins (anonymous: per address)."""
    from fastapi.testclient import TestClient

    from server import db
    from server.main import create_app

    url = f"sqlite:///{tmp_path / 'a.db'}"
    db.upgrade(url)
    settings = Settings(data_dir=tmp_path, database_url=url, broker_url="memory://", view3d_anonymous_per_minute=3)
    app = create_app(settings)
    try:
        client = TestClient(app)
        codes = [client.get("/web/api/view3d/nothing/100/realsense/0").status_code for _ in range(5)]
        assert codes == [404, 404, 404, 429, 429]
        assert app.state.rate_limits.limiter.count(app.state.rate_limits.limits.view3d_anonymous, "testclient") == 3
    finally:
        db.dispose_engines()


def test_hits_start_no_expiry_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    """``limits``' memory storage started a thread that scanned every key after each hit; ours
    sweeps inline at most every SWEEP_SECONDS (a hit then costs O(1), whatever the key count)."""
    import threading

    rl, limit = Limiter(), Limit("t", 5, 60)
    for i in range(20_000):
        rl.hit(limit, f"k{i}")
    started: list[object] = []
    real = threading.Thread.start
    monkeypatch.setattr(threading.Thread, "start", lambda self: (started.append(self), real(self))[1])
    t0 = time.perf_counter()
    for i in range(2_000):
        rl.hit(limit, f"k{i}")
        time.sleep(0) if i % 100 else time.sleep(0.011)  # past the parent's 10 ms timer now and then
    assert started == []
    assert time.perf_counter() - t0 < 5
