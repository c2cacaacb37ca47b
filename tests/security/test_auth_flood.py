"""Floods of password hashing against ``suctionboard serve`` as shipped (1 and 2 workers): failed
log-ins and password changes must neither keep the server's memory (issue 24 row 1: one argon2
buffer of 19 MiB retained per thread arena) nor starve the rest of the site (row 5: hashing held
the request thread pool, so leaderboard GETs waited seconds).

Memory: peak RSS growth (VmHWM after a reset, through /proc) <= 64 MiB, and VmRSS back within
16 MiB of its baseline. Latency: the leaderboard's p50 and max while a flood runs (generous
behavioural bounds; the figures are measured in ``bench/auth_flood.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.security import auth_load as L
from tests.security.conftest import _figures
from tests.security.stack import SERVER_BOUND_MIB, Meter, Stack, start_stack

SETTLED_MIB = 16
PASSWORD = "correct horse battery"


def _stack(tmp: Path, redis_url: str, tiny_dataset: Path, workers: int) -> Stack:
    from server import accounts
    from server.models import User
    from sqlalchemy import select

    stack = start_stack(tmp, f"sqlite:///{tmp / 'sb.db'}", redis_url, tiny_dataset, with_worker=False,
                        workers=workers)
    with stack.session() as s:
        alice = s.scalar(select(User).where(User.name == "alice"))
        accounts.set_password(s, alice, PASSWORD, stack.settings)
    # warm-up: the dummy hash, one real log-in and one leaderboard render, so the baseline holds them
    assert L.login(stack.url, "alice", PASSWORD, source="127.0.0.200").status_code == 200
    L.failed_logins(stack.url, ["127.0.0.200"], 2, tag="warm")
    assert stack.request("GET", L.BOARD).status_code == 200
    return stack


@pytest.fixture(params=[1, 2], ids=["workers1", "workers2"])
def flood_stack(request: pytest.FixtureRequest, tmp_path: Path, redis_url: str,
                tiny_dataset: Path) -> Iterator[Stack]:
    from server import db

    stack = _stack(tmp_path, redis_url, tiny_dataset, request.param)
    stack.workers = request.param  # type: ignore[attr-defined]  # for the figures' names
    try:
        yield stack
    finally:
        stack.server.stop()
        db.dispose_engines()


def _measured(stack: Stack, name: str, flood) -> tuple[float, float, object]:  # type: ignore[no-untyped-def]
    pids = stack.server.pids()
    meter = Meter({"server": stack.server.pids})
    meter.start()
    base = L.rss_mib(pids)
    result = flood()
    peak = meter.stop()["server"]
    settled = L.settled_rss_growth(pids, base)
    _figures.add(name, {"server": peak, "settled": settled}, [])
    return peak, settled, result


@pytest.mark.slow
def test_failed_logins_and_password_changes_give_memory_back(flood_stack: Stack) -> None:
    stack = flood_stack
    workers = stack.workers  # type: ignore[attr-defined]
    runs = [
        ("20 failed log-ins, one address", lambda: L.failed_logins(stack.url, [None], 20, tag="one")),
        # 2 at a time per address: 20 in flight, within the pool's queue, so all 200 are hashed
        ("200 failed log-ins, 10 addresses",
         lambda: L.failed_logins(stack.url, L.loopback(10), 20, concurrency=2, tag="ten")),
        ("100 password changes, one token",
         lambda: L.password_changes(stack.url, stack.tokens["alice"], 100, PASSWORD, PASSWORD + "!")),
    ]
    for name, flood in runs:
        peak, settled, codes = _measured(stack, f"auth-flood[w{workers}] {name}", flood)
        assert all(c in (200, 401, 403, 422, 429, 503) for c in codes), (name, codes)  # type: ignore[attr-defined]
        if "log-ins" in name:
            assert codes[401] >= 0.9 * sum(codes.values()), (name, codes)  # type: ignore[index]  # really hashed
        assert peak <= SERVER_BOUND_MIB, f"{name}: server peak grew {peak} MiB ({codes})"
        assert settled <= SETTLED_MIB, f"{name}: server RSS stayed {settled} MiB above its baseline ({codes})"


@pytest.mark.slow
def test_hashing_floods_do_not_stall_the_leaderboard(flood_stack: Stack) -> None:
    """Leaderboard p50 < 20 ms and max < 0.5 s during 200 failed log-ins and 100 password changes,
    over figures measured on the same server just before (this machine is shared): with no flood
    for the log-ins; for the password changes, which are refused before any hash now, also during
    100 cheap authenticated GETs of the same shape (what any burst of requests costs)."""
    import time

    stack = flood_stack
    token = stack.tokens["alice"]
    with L.Probe(stack.url) as quiet:
        time.sleep(3)
    with L.Probe(stack.url) as during_logins:  # 20 in flight: every log-in is hashed, for seconds
        codes = L.failed_logins(stack.url, L.loopback(10), 20, concurrency=2, tag="lat")
    # the bursts last a fraction of a second: three rounds each, interleaved, pooled
    during_gets, during_changes = L.Probe(stack.url), L.Probe(stack.url)
    gets, changes = L.Counter(), L.Counter()
    for _ in range(3):
        with L.Probe(stack.url) as probe:
            gets += L.authenticated_gets(stack.url, token, 100)
        during_gets.merge(probe)
        with L.Probe(stack.url) as probe:
            changes += L.password_changes(stack.url, token, 100, PASSWORD)
        during_changes.merge(probe)
    figures = {"quiet": quiet.summary(), "logins": during_logins.summary(), "gets": during_gets.summary(),
               "changes": during_changes.summary()}
    _figures.add(f"auth-flood-latency[w{stack.workers}]", {"server": 0}, [])
    print(figures)
    assert sum(codes.values()) == 200 and gets == {200: 300}, (codes, gets)
    assert not (during_logins.errors or during_gets.errors or during_changes.errors), figures
    # p50 bounds: 20 ms over the quiet p50 during the log-ins; during the (short, ~15-sample)
    # bursts of refused password changes, 20 ms over 1.5 x the same-shaped bursts of GETs
    bound = {"logins": 20 + figures["quiet"]["p50_ms"],
             "changes": 20 + 1.5 * max(figures["quiet"]["p50_ms"], figures["gets"]["p50_ms"])}
    for phase, p50 in bound.items():
        assert figures[phase]["requests"] >= 5, figures
        assert figures[phase]["p50_ms"] < p50, (phase, p50, figures)
        assert figures[phase]["max_ms"] < 500 + figures["quiet"]["max_ms"], figures
    # every hash the flood asked for was computed, or refused with a status that says when to retry
    assert set(codes) <= {401, 429, 503}, codes
    assert set(changes) <= {422, 429} and changes[429] >= 290, changes  # new == current refused; changes limited
