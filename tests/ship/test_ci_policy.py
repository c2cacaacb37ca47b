"""The CI policy plugin (``tests/fixtures/ci_policy.py``): under ``CI=true`` an unlisted skip fails
the run, a listed one does not, an empty parameter set fails at collection, and the per-area counts
are printed. Each case runs pytest in a child process on a small generated test file: the first one
with every installed pytest plugin (as the suite runs), the others with only the CI policy plugin
(plugin autoload off: the installed plugins, dash's and schemathesis' above all, cost a few CPU
seconds per pytest start and take no part in what those cases check). The ``parallel`` cases run
the child on 2 pytest-xdist processes, as ``bin/run-tests`` does: the reports then reach the plugin
in the controller from the workers, and the same rules and counts must come out."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SAMPLE = '''
import pytest

def test_passes():
    assert True

def test_skips():
    pytest.skip("no widget here")
'''

#: for the parallel cases: enough tests that both processes run some (one work unit each at a time)
PARALLEL_SAMPLE = SAMPLE + '''
@pytest.mark.parametrize("n", range(6))
def test_more(n):
    assert n >= 0

@pytest.mark.xfail(reason="a known bug", strict=True)
def test_known_bug():
    assert False
'''

#: what bin/run-tests adds for its 2 processes
PARALLEL = ["-p", "xdist.plugin", "-n", "2", "--dist", "loadgroup", "--no-loadscope-reorder"]


def _pytest(tmp_path: Path, source: str, ci: bool, allowlist: str | None = None,
            all_plugins: bool = False, parallel: bool = False) -> subprocess.CompletedProcess:
    (tmp_path / "test_sample.py").write_text(source)
    env = {k: v for k, v in os.environ.items()
           if k not in ("CI", "SUCTIONBOARD_SKIP_ALLOWLIST", "PYTEST_DISABLE_PLUGIN_AUTOLOAD")
           and not k.startswith("PYTEST_XDIST_")}  # when this suite itself runs on xdist workers
    if not all_plugins:
        env["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] = "1"  # the policy plugin is loaded explicitly (-p) either way
    if ci:
        env["CI"] = "true"
    if allowlist is not None:
        (tmp_path / "allow.toml").write_text(allowlist)
        env["SUCTIONBOARD_SKIP_ALLOWLIST"] = str(tmp_path / "allow.toml")
    env["PYTHONPATH"] = str(ROOT)
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "tests.fixtures.ci_policy", "-c", str(ROOT / "pyproject.toml"),
                           "--rootdir", str(tmp_path), "-p", "no:cacheprovider", *(PARALLEL if parallel else []),
                           str(tmp_path / "test_sample.py")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)


def test_unlisted_skip_fails_under_ci(tmp_path):
    r = _pytest(tmp_path, SAMPLE, ci=True, all_plugins=True)  # alongside every installed plugin, as in CI
    assert r.returncode == 1, r.stdout
    assert "skips not on tests/ci_skip_allowlist.toml (a failure under CI=true)" in r.stdout
    assert "test_sample.py::test_skips: Skipped: no widget here" in r.stdout
    assert "executed    1  passed    1" in r.stdout


def test_skip_is_only_reported_outside_ci(tmp_path):
    r = _pytest(tmp_path, SAMPLE, ci=False)
    assert r.returncode == 0, r.stdout
    assert "test_sample.py::test_skips" in r.stdout


def test_listed_skip_passes_under_ci(tmp_path):
    r = _pytest(tmp_path, SAMPLE, ci=True,
                allowlist='[[allow]]\nnodeid = "*test_sample.py::test_skips"\nreason = "the widget is optional"\n')
    assert r.returncode == 0, r.stdout


def test_allowlist_entry_without_reason_is_refused(tmp_path):
    r = _pytest(tmp_path, SAMPLE, ci=True, allowlist='[[allow]]\nnodeid = "*test_skips"\nreason = " "\n')
    assert r.returncode != 0
    assert "needs a nodeid and a reason" in r.stdout + r.stderr


def test_unlisted_skip_and_xfail_fail_under_ci_in_parallel(tmp_path):
    r = _pytest(tmp_path, PARALLEL_SAMPLE, ci=True, parallel=True)
    assert "2 workers [9 items]" in r.stdout, r.stdout  # really on 2 processes
    assert r.returncode == 1, r.stdout
    assert "skips not on tests/ci_skip_allowlist.toml (a failure under CI=true)" in r.stdout
    assert "test_sample.py::test_skips: Skipped: no widget here" in r.stdout
    assert "test_sample.py::test_known_bug: a known bug" in r.stdout
    # the counts gathered from both processes: 7 passed, 2 skipped (the skip and the xfail)
    assert "executed    7  passed    7  failed   0  errors   0  skipped   2" in r.stdout, r.stdout


def test_listed_skips_pass_under_ci_in_parallel(tmp_path):
    r = _pytest(tmp_path, PARALLEL_SAMPLE, ci=True, parallel=True, allowlist=(
        '[[allow]]\nnodeid = "*test_sample.py::test_skips"\nreason = "the widget is optional"\n'
        '[[allow]]\nnodeid = "*test_sample.py::test_known_bug"\nreason = "fixed by the next release"\n'))
    assert r.returncode == 0, r.stdout
    assert "executed    7  passed    7" in r.stdout


def test_failure_in_a_worker_fails_the_run_in_parallel(tmp_path):
    r = _pytest(tmp_path, PARALLEL_SAMPLE.replace("assert n >= 0", "assert n != 4"), ci=False, parallel=True)
    assert r.returncode == 1, r.stdout
    assert "executed    7  passed    6  failed   1" in r.stdout, r.stdout


def test_empty_parameter_set_fails_at_collection(tmp_path):
    r = _pytest(tmp_path, "import pytest\n\n@pytest.mark.parametrize('x', [])\ndef test_x(x):\n    pass\n", ci=False)
    assert r.returncode != 0
    assert "Empty parameter set" in r.stdout


def test_the_repository_allowlist_has_reasons():
    from tests.fixtures.ci_policy import ALLOWLIST, load_allowlist

    entries = load_allowlist(ALLOWLIST)
    assert all(len(e["reason"]) > 20 for e in entries)
