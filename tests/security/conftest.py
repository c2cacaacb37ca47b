"""Fixtures of the hostile-input suite: one real stack (server + worker processes, redis, SQLite)
per module, and ``case``: per-case memory meters, 5xx accounting and the nothing-left-behind check."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.security.stack import SERVER_BOUND_MIB, WORKER_BOUND_MIB, Figures, Meter, Stack, start_stack

_figures = Figures()


@pytest.fixture(scope="session")
def figures() -> Iterator[Figures]:
    yield _figures
    if _figures.cases:
        _figures.write()
        print("\nhostile-input suite:", _figures.summary())


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, tiny_dataset: Path, redis_server) -> Iterator[Stack]:  # type: ignore[no-untyped-def]
    from server import db
    from tests.fixtures.services import start_worker

    tmp = tmp_path_factory.mktemp("security")
    n = 40 + len(list(tmp.parent.iterdir())) % 20
    redis_server.client(n).flushdb()
    incoming = tmp / "var" / "archives" / ".incoming"
    incoming.mkdir(parents=True)
    (incoming / "stale-upload.part").write_bytes(b"left by a crash")
    workers: list = []

    def factory(env, **options):  # type: ignore[no-untyped-def]
        w = start_worker(env, tmp / "worker.log", **options)
        workers.append(w)
        return w

    s = start_stack(tmp, f"sqlite:///{tmp / 'sb.db'}", redis_server.url(n), tiny_dataset, with_worker=True,
                    worker_factory=factory)
    try:
        yield s
    finally:
        s.server.stop()
        for w in workers:
            w.kill()
        db.dispose_engines()


@pytest.fixture
def case(request: pytest.FixtureRequest, stack: Stack, figures: Figures) -> Iterator[Stack]:
    """Measure one case: peak RSS growth of the server and worker processes within bounds, no 5xx,
    nothing left behind in storage/.incoming."""
    groups = {"server": stack.server.pids}
    if stack.worker is not None:
        worker = stack.worker
        groups["worker"] = lambda: [worker.pid, *worker.children()]
    meter = Meter(groups)
    stack.statuses, stack.expected_5xx = [], []
    meter.start()
    yield stack
    growth = meter.stop()
    figures.add(request.node.nodeid.split("::", 1)[-1], growth, list(stack.statuses), list(stack.expected_5xx))
    unexpected = figures.cases[-1]["unexpected_5xx"]
    assert not unexpected, f"5xx responses: {stack.statuses}"
    assert growth["server"] <= SERVER_BOUND_MIB, f"server grew {growth['server']} MiB"
    assert growth.get("worker", 0) <= WORKER_BOUND_MIB, f"worker grew {growth['worker']} MiB"
    assert stack.leftovers() == []
