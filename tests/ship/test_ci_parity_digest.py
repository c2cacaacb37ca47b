"""The CI's parity digest plugin (``.ci/ci_parity_digest.py``) writes the same file whether the
golden cases were scored in one process or in the workers of a parallel run (``bin/run-tests``:
2 pytest-xdist processes), which is what ``.ci/no-fma`` compares its own run against.

A child pytest runs a small stand-in ``test_parity.py`` (a module-scoped ``scored`` fixture over
four cases, its results fixed arrays) with the plugin, once serially and once on 2 processes; the
two digest files must be equal and hold every case."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

STAND_IN = '''
from types import SimpleNamespace

import numpy as np
import pytest

CASES = [SimpleNamespace(id=f"case{i}") for i in range(2)]
PARAMS = [(c, p) for c in CASES for p in ("compiled", "numpy")]


def view(seed):
    rng = np.random.default_rng(seed)
    a = rng.random(5)
    return SimpleNamespace(rows=np.arange(5), obj_index=np.arange(5) % 2, collision=a > 0.5, seal=a,
                           wrench=a * 2, precision=a.astype(np.float32), nms=None)


@pytest.fixture(scope="module", params=PARAMS, ids=[f"{c.id}-{p}" for c, p in PARAMS])
def scored(request):
    case, path = request.param
    seed = int(case.id[-1])
    results = [SimpleNamespace(res=np.full((2, 3), seed / 7), views=[view(seed), view(seed + 10)])]
    return None, None, None, None, results, case


@pytest.mark.parametrize("n", range(3))
def test_uses_the_case(scored, n):
    assert scored[4][0].res.shape == (2, 3)
'''


def _digest_run(tmp_path: Path, name: str, parallel: bool) -> dict:
    (tmp_path / "test_parity.py").write_text(STAND_IN)
    out = tmp_path / f"{name}.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}
    env.update(PYTEST_DISABLE_PLUGIN_AUTOLOAD="1", SUCTIONBOARD_PARITY_DIGEST=str(out),
               PYTHONPATH=os.pathsep.join([str(ROOT / ".ci"), str(ROOT)]))
    args = ["-p", "xdist.plugin", "-n", "2", "--dist", "loadgroup", "--no-loadscope-reorder"] if parallel else []
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "ci_parity_digest", "-p", "no:cacheprovider",
                        "--rootdir", str(tmp_path), "-c", os.devnull, *args, str(tmp_path / "test_parity.py")],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert ("2 workers [12 items]" in r.stdout) == parallel, r.stdout
    return json.loads(out.read_text())


def test_digest_of_a_parallel_run_equals_the_serial_one(tmp_path):
    serial = _digest_run(tmp_path, "serial", parallel=False)
    parallel = _digest_run(tmp_path, "parallel", parallel=True)
    assert sorted(serial["cases"]) == ["case0-compiled", "case0-numpy", "case1-compiled", "case1-numpy"]
    assert parallel == serial
    assert serial["cases"]["case0-compiled"] != serial["cases"]["case1-compiled"]  # the digest sees the data


def test_a_case_scored_twice_with_different_results_is_recorded_as_differing():
    spec = importlib.util.spec_from_file_location("ci_parity_digest_under_test", ROOT / ".ci" / "ci_parity_digest.py")
    plugin = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(plugin)
    plugin._merge({"a-compiled": "1" * 64, "b-compiled": "2" * 64})
    plugin._merge({"a-compiled": "1" * 64, "b-compiled": "3" * 64})  # b from another worker, different
    assert {"a-compiled": "1" * 64, "b-compiled": f"differ: {'2' * 64} {'3' * 64}"} == plugin._DIGESTS
