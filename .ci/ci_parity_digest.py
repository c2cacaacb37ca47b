"""pytest plugin for CI: a digest of every golden parity result, to compare two runs bit for bit.

Loaded with ``-p ci_parity_digest`` (``PYTHONPATH=.ci``). For each parameter of the ``scored``
fixture of ``tests/evaluator/test_parity.py`` (one golden case on one path, compiled or numpy) it
hashes the exact bytes of everything scored — ``res`` and, per view, the kept rows, object
indices, collision flags, seal, wrench and precision, and the NMS survivors — and writes
``{"kernels": <the loaded evaluator._kernels file or null>, "cases": {id: sha256}}`` as JSON to
``$SUCTIONBOARD_PARITY_DIGEST`` at the end of the session. ``.ci/no-fma`` compares the digests of
the main run with those of a run without FMA.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest

_DIGESTS: dict[str, str] = {}


def _digest(results) -> str:
    h = hashlib.sha256()

    def add(a) -> None:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())

    for r in results:
        add(r.res)
        for d in r.views:
            for a in (d.rows, d.obj_index, d.collision, d.seal, d.wrench, d.precision, d.nms):
                add(np.zeros(0) if a is None else a)
    return h.hexdigest()


@pytest.hookimpl(hookwrapper=True)
def pytest_fixture_setup(fixturedef, request):
    outcome = yield
    if fixturedef.argname == "scored" and request.node.path.name == "test_parity.py":
        case, path = request.param
        _DIGESTS[f"{case.id}-{path}"] = _digest(outcome.get_result()[4])


def pytest_sessionfinish(session, exitstatus):
    out = os.environ.get("SUCTIONBOARD_PARITY_DIGEST")
    if not out:
        return
    from evaluator import kernels

    compiled = kernels._compiled
    with open(out, "w") as f:
        json.dump({"kernels": compiled.__file__ if compiled else None, "cases": _DIGESTS}, f, indent=1, sort_keys=True)
