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
"""

from __future__ import annotations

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


def _module(item: pytest.Item) -> str:
    return item.nodeid.split("::", 1)[0]


def _shares_a_fixture(item: pytest.Item) -> bool:
    """Does the test use a module- or class-scoped fixture (one built for several tests)?"""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(defs and defs[-1].scope in ("module", "class", "package") for defs in info.name2fixturedefs.values())


@pytest.hookimpl(trylast=True)  # after pytest has grouped the tests by their parametrised fixtures
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:  # noqa: ARG001
    grouped = {_module(item) for item in items if _shares_a_fixture(item)}
    for item in items:
        if _module(item) in grouped:
            item.add_marker(pytest.mark.xdist_group(_module(item)))
    rank = {path: i for i, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(_module(item), len(rank)))  # stable: the order inside a module stays
