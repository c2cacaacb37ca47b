"""The upload path never blocks the event loop on the disk (``server.uploads``, ``server.submissions``).

A real uvicorn server in this process; the archive's disk writes are made to stall (a "slow
disk": the first write of the upload waits until the test lets it go). While a multi-MB upload
is stuck in that write, ``GET /api/v1/health`` must answer: it could not if the write ran on the
event loop (the loop would be stuck in it). Then the write is released and the upload is accepted.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from server import uploads
from tests.server.helpers import BENCH, member_names, tar_archive
from tests.server.live import live_server

STALL_LIMIT_S = 60.0  # the stalled write gives up after this long (never reached when the test passes)


def _big_npz(rows: int) -> bytes:
    import io

    buf = io.BytesIO()
    d = np.random.default_rng(0).normal(size=(rows, 3))
    arr = np.hstack([np.linspace(1, 0, rows)[:, None], d / np.linalg.norm(d, axis=1, keepdims=True),
                     np.random.default_rng(1).uniform(-0.1, 0.1, (rows, 3))])
    np.savez(buf, arr)
    return buf.getvalue()


@pytest.fixture
def live(_sqlite_template: Path, tmp_path: Path):  # type: ignore[no-untyped-def]
    with live_server(_sqlite_template, tmp_path, upload_rate_grace=120.0) as server:
        yield server.url, server.tokens


def test_health_answers_while_an_upload_is_stuck_in_a_disk_write(live, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    url, tokens = live
    entered, release = threading.Event(), threading.Event()
    on_loop: list[bool] = []  # per write: was it called on a thread running an event loop?
    real_write = uploads._Sink.write

    def slow_write(self: Any, data: Any) -> None:
        try:
            asyncio.get_running_loop()
            on_loop.append(True)
        except RuntimeError:
            on_loop.append(False)
        if not entered.is_set():
            entered.set()
            release.wait(STALL_LIMIT_S)
        real_write(self, data)

    monkeypatch.setattr(uploads._Sink, "write", slow_write)
    names = member_names()
    archive = tar_archive({names[0]: _big_npz(100_000), **{n: _big_npz(8) for n in names[1:]}})
    assert len(archive) > 4 << 20  # multi-MB: several write batches
    result: dict[str, Any] = {}

    def upload() -> None:
        result["response"] = httpx.post(
            f"{url}/api/v1/submissions", params={"benchmark": BENCH, "camera": "realsense", "method_name": "Slow disk"},
            headers={"Authorization": f"Bearer {tokens['alice']}", "Content-Type": "application/x-tar"},
            content=archive, timeout=STALL_LIMIT_S + 30)

    uploader = threading.Thread(target=upload)
    uploader.start()
    try:
        assert entered.wait(30), "the upload never reached its first disk write"
        health = httpx.get(f"{url}/api/v1/health", timeout=10)  # the event loop is free: it answers now
        assert health.status_code == 200 and health.json()["status"] == "ok"
        assert uploader.is_alive() and "response" not in result  # the upload is still stuck in its write
    finally:
        release.set()
        uploader.join(STALL_LIMIT_S + 40)
    r = result["response"]
    assert r.status_code == 202, r.text
    assert len(on_loop) >= 2 and not any(on_loop)  # several batches, none written on the event loop
