"""pytest plugin for CI: a digest of every golden parity result, to compare two runs bit for bit.

Loaded with ``-p ci_parity_digest`` (``PYTHONPATH=.ci``). For each parameter of the ``scored`` and
``edge_scored`` fixtures of ``tests/evaluator/test_parity.py`` (one golden case, or one crafted
edge case, on one path, compiled or numpy) it
hashes the exact bytes of everything scored — ``res`` and, per view, the kept rows, object
indices, collision flags, seal, wrench and precision, and the NMS survivors — and writes
``{"kernels": <the loaded evaluator._kernels file or null>, "cases": {id: sha256}}`` as JSON to
``$SUCTIONBOARD_PARITY_DIGEST`` at the end of the session. ``.ci/no-fma`` compares the digests of
the main run with those of a run without FMA.

Under pytest-xdist the cases are scored in the worker processes: each worker hands its digests and
its loaded kernels file to the controller (``workeroutput``, read in ``pytest_testnodedown``), which
merges them and writes the same file as a serial run. A case scored in two processes must give one
digest; two different ones are recorded as ``"differ: <a> <b>"``, which matches no other run.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest

_DIGESTS: dict[str, str] = {}
_KERNELS: set[str | None] = set()  # the kernels file of each process that scored a case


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
    if fixturedef.argname in ("scored", "edge_scored") and request.node.path.name == "test_parity.py":
        case, path = request.param
        _DIGESTS[f"{case.id}-{path}"] = _digest(outcome.get_result()[4])


def _merge(digests: dict[str, str]) -> None:
    for key, value in digests.items():
        seen = _DIGESTS.setdefault(key, value)
        if seen != value:
            _DIGESTS[key] = f"differ: {seen} {value}"


def _kernels_file() -> str | None:
    from evaluator import kernels

    compiled = kernels._compiled
    return compiled.__file__ if compiled else None


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # xdist controller: a worker has finished
    output = getattr(node, "workeroutput", {})
    if "parity_digests" in output:
        _merge(output["parity_digests"])
        _KERNELS.update(output["parity_kernels"])


def pytest_sessionfinish(session, exitstatus):
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:  # an xdist worker: the controller writes the file
        workeroutput["parity_digests"] = dict(_DIGESTS)
        workeroutput["parity_kernels"] = [_kernels_file()] if _DIGESTS else []
        return
    out = os.environ.get("SUCTIONBOARD_PARITY_DIGEST")
    if not out:
        return
    kernels = _KERNELS or {_kernels_file()}  # serial: this process's; xdist: the workers' that scored
    loaded = next(iter(kernels)) if len(kernels) == 1 else f"differ: {sorted(map(str, kernels))}"
    with open(out, "w") as f:
        json.dump({"kernels": loaded, "cases": _DIGESTS}, f, indent=1, sort_keys=True)
