"""Quota races against a real server process on SQLite and on PostgreSQL: 20 concurrent uploads of
one user never get more than ``max_in_flight`` in flight, nor more than ``quota_per_day`` in a day.

No worker consumes the queue here, so every accepted upload stays ``uploaded`` (in flight).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select

from tests.security import hostile as H
from tests.security.conftest import _figures
from tests.security.stack import SERVER_BOUND_MIB, Meter, start_stack

UPLOADS = 20


def _race(stack: Any, who: str) -> list[int]:
    archives = [H.zip_of({H.VIEW0: os.urandom(64) + bytes([i])}) for i in range(UPLOADS)]
    with ThreadPoolExecutor(UPLOADS) as pool:
        responses = list(pool.map(lambda data: stack.upload(data, who=who), archives))
    return [r.status_code for r in responses]


@pytest.mark.parametrize("limit", ["in_flight", "per_day"])
def test_concurrent_uploads_cannot_beat_the_quota(database_url: str, redis_url: str, tiny_dataset: Path,
                                                   tmp_path: Path, limit: str) -> None:
    from server import db
    from server.models import Submission, User

    overrides = {"max_in_flight": 3} if limit == "in_flight" else {"max_in_flight": 50, "quota_per_day": 10}
    stack = start_stack(tmp_path, database_url, redis_url, tiny_dataset, with_worker=False, **overrides)
    try:
        meter = Meter({"server": stack.server.pids})
        meter.start()
        codes = _race(stack, "alice")
        growth = meter.stop()
        _figures.add(f"quota-race[{database_url.split(':')[0]}-{limit}]", growth, codes)
        expected = 3 if limit == "in_flight" else 10
        assert codes.count(202) == expected and codes.count(429) == UPLOADS - expected, codes
        with stack.session() as s:
            alice = s.scalar(select(User.id).where(User.name == "alice"))
            rows = s.scalar(select(func.count(Submission.id)).where(Submission.owner_id == alice))
        assert rows == expected
        assert growth["server"] <= SERVER_BOUND_MIB
        assert stack.leftovers() == []
    finally:
        stack.server.stop()
        db.dispose_engines()
