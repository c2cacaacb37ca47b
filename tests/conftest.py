"""Root test configuration: the CI policy plugin (no silent skips), the shared fixtures, and the
order of the tests for the parallel run.

``bin/run-tests`` runs the suite on 2 processes (pytest-xdist, ``--dist loadgroup
--no-loadscope-reorder``): the controller hands out one work unit at a time, in collection order,
to whichever process has fewer than 3 tests queued. A work unit is one test, or every test of an
``xdist_group``. Here, at collection:

- a module whose tests share a module- or class-scoped fixture (a stack of server and workers, the
  scored golden cases, a redis server) is one group, so that fixture is built once, in one process
  (the same as a serial run), and its tests run one after the other as they were written;
- the modules that take longest (:data:`LONGEST_FIRST`) are moved to the front, so the two processes
  finish together instead of one of them starting a two-minute test at the end.

Neither changes what a test does or checks: the order of the tests inside a module is kept.

Every test that needs a stack (a server or worker process, redis, PostgreSQL, Chromium, a fresh
clone) is also marked ``stack`` here, without anyone having to remember it: by the fixtures it uses
(:data:`STACK_FIXTURES`, the whole fixture closure), by the markers it carries (:data:`STACK_MARKERS`)
or because its module uses one of the helpers that start processes (:data:`STACK_HELPERS`).
``bin/run-tests --fast`` runs the rest (``-m "not stack"``).
"""

from __future__ import annotations

import types

import pytest

pytest_plugins = ["tests.fixtures.ci_policy", "tests.fixtures.datasets", "tests.fixtures.postgres", "tests.fixtures.services"]

#: the slowest modules, longest first (seconds of setup + call + teardown in CI's junit, serial run
#: on 2 cores); every other module follows in collection order. Only the order depends on this list.
LONGEST_FIRST = [
    "tests/worker/test_fault_matrix.py",  # 173 s, one group (module-scoped redis server)
    "tests/ship/test_fresh_clone.py",  # 130 s, one test (a clone, its own venv and pip install)
    "tests/worker/test_faults.py",  # 47 s
    "tests/baselines/test_on_tiny.py",  # 41 s
    "tests/security/test_account_limits.py",  # ~60 s (40,000 limited requests; 150 s on a loaded box)
    "tests/security/test_auth_flood.py",  # ~55 s (four servers, 1 and 2 workers)
    "tests/security/test_hostile_inputs.py",  # 39 s, one group (module-scoped stack)
    "tests/web/test_pages.py",  # 29 s
    "tests/worker/test_recovery.py",  # 25 s
    "tests/synth/test_pipeline.py",  # 24 s
    "tests/worker/test_e2e.py",  # 20 s
    "tests/web/test_accounts_browser.py",  # 20 s
    "tests/server/test_schemathesis.py",  # 18 s
    "tests/server/test_uploads.py",  # 16 s
    "tests/security/test_quota_race.py",  # 14 s
    "tests/evaluator/test_kernels.py",  # 14 s
    "tests/evaluator/test_parity.py",  # 12 s, one group (module-scoped scored cases)
]


#: fixtures that start (or need) a redis server, PostgreSQL, worker processes, a server stack or Chromium
STACK_FIXTURES = frozenset({
    "redis_server", "redis_url", "postgres_server", "postgres_url", "_postgres_template", "worker_factory",
    "stack", "case", "browser", "page",
})
#: markers that say the same (``database_url[postgres]`` carries ``postgres``; the fresh clone ``slow``)
STACK_MARKERS = frozenset({"slow", "e2e", "browser", "postgres"})
#: helper modules whose callables start processes: a test module that imports anything from them
#: is a stack module as a whole (the helpers are called inside test bodies, not through fixtures)
STACK_HELPERS = frozenset({"tests.server.live", "tests.security.stack", "tests.security.auth_load"})
#: single process-starting callables imported by name from a module that also has harmless helpers
STACK_CALLABLES = frozenset({("tests.fixtures.services", "start_worker"), ("tests.fixtures.services", "RedisServer")})


def _uses_a_stack_helper(module: object) -> bool:
    """Does the test module hold a stack helper module, or anything defined in one, in its globals?"""
    for value in vars(module).values():
        if isinstance(value, types.ModuleType):
            owner, name = value.__name__, None
        else:
            owner, name = getattr(value, "__module__", None), getattr(value, "__name__", None)
        if not isinstance(owner, str):
            continue
        if owner in STACK_HELPERS or (owner, name) in STACK_CALLABLES or owner.split(".")[0] == "playwright":
            return True
    return False


def _needs_a_stack(item: pytest.Item) -> bool:
    if STACK_FIXTURES.intersection(getattr(item, "fixturenames", ())):
        return True
    if any(mark.name in STACK_MARKERS for mark in item.iter_markers()):
        return True
    module = getattr(item, "module", None)
    return module is not None and _uses_a_stack_helper(module)


def _module(item: pytest.Item) -> str:
    return item.nodeid.split("::", 1)[0]


def _shares_a_fixture(item: pytest.Item) -> bool:
    """Does the test use a module- or class-scoped fixture (one built for several tests)?"""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(defs and defs[-1].scope in ("module", "class", "package") for defs in info.name2fixturedefs.values())


@pytest.hookimpl(tryfirst=True)  # before ``-m`` selects on the marker
def pytest_itemcollected(item: pytest.Item) -> None:
    if _needs_a_stack(item):
        item.add_marker(pytest.mark.stack)


@pytest.hookimpl(trylast=True)  # after pytest has grouped the tests by their parametrised fixtures
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    grouped = {_module(item) for item in items if _shares_a_fixture(item)}
    for item in items:
        if _module(item) in grouped:
            item.add_marker(pytest.mark.xdist_group(_module(item)))
    rank = {path: i for i, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(_module(item), len(rank)))  # stable: the order inside a module stays
