"""A real uvicorn server in a thread of the test process, on a fresh migrated SQLite database
(for tests that need real HTTP: streaming bodies, the ``suctionboard`` client)."""

from __future__ import annotations

import shutil
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from server.settings import Settings
from tests.fixtures.services import free_port, wait_for
from tests.server.helpers import make_settings, seed


@dataclass
class LiveServer:
    url: str
    settings: Settings
    tokens: dict[str, str]
    enqueued: list[tuple[int, int]] = field(default_factory=list)


@contextmanager
def live_server(sqlite_template: Path, tmp_path: Path, **overrides: Any) -> Iterator[LiveServer]:
    """Serve ``create_app`` (users admin/alice/bob, benchmark ``tiny``; enqueued runs recorded)."""
    import uvicorn

    from server.main import create_app

    db = tmp_path / "suctionboard.db"
    shutil.copyfile(sqlite_template, db)
    settings = make_settings(f"sqlite:///{db}", tmp_path, **overrides)
    live = LiveServer("", settings, seed(settings))
    app = create_app(settings, include_web=False)
    app.state.enqueuer = lambda sid, run: live.enqueued.append((sid, run))
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    live.url = f"http://127.0.0.1:{port}"
    try:
        wait_for(lambda: httpx.get(f"{live.url}/api/v1/health", timeout=2).status_code == 200, 20, 0.1, "the server")
        yield live
    finally:
        server.should_exit = True
        thread.join(10)
