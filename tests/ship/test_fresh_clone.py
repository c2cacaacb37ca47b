"""Fresh-clone test: the repository alone is the whole project.

Clone it into an empty folder (no sibling folders, so nothing from beside the repository can be
read), then, as a new user would, with the README's two commands as written:

1. ``bin/run-tests`` on a fast subset that includes the golden parity tests, under ``CI=true`` (so
   a skip would fail it): it creates the clone's own ``.venv`` and installs the project;
2. ``bin/run-service --preset tiny``: the service answers and prints its URL and an admin token,
   the pages show the background set-up's progress, the leaderboard fills with the seeded
   baselines, and Ctrl-C (SIGINT) stops everything.

The install may use the wheelhouse that ``.ci/run`` fills (its ``PIP_FIND_LINKS``/``PIP_NO_INDEX``
are inherited), but always byte-compiles as a new user's does (``PIP_NO_COMPILE`` is dropped: without
the ``.pyc`` files the service's background set-up writes its first status late).

Slow (a full ``pip install`` into a new venv): runs in CI (``CI=true``) or with
``SUCTIONBOARD_SMOKE=1``; skipped otherwise.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.fixtures.services import free_port, wait_for

ROOT = Path(__file__).resolve().parents[2]
RUN = os.environ.get("CI") == "true" or os.environ.get("SUCTIONBOARD_SMOKE") == "1"

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not RUN, reason="set SUCTIONBOARD_SMOKE=1 (always on in CI)")]


def test_fresh_clone_runs_service_and_populates_leaderboard(tmp_path):
    import httpx

    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    empty = tmp_path / "empty"
    empty.mkdir()
    clone = empty / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    assert sorted(p.name for p in empty.iterdir()) == ["clone"]  # no siblings: the clone stands alone
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("SUCTIONBOARD_", "PYTEST_")) and k not in ("VIRTUAL_ENV", "PIP_NO_COMPILE")}
    env["PYTHON"] = shutil.which("python3.11") or shutil.which("python3") or sys.executable
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)

    # 1. the test command on a fast subset with the golden parity tests, CI policy on
    t0 = time.monotonic()
    tests = subprocess.run(["bin/run-tests", "tests/evaluator/test_parity.py", "-q",
                            f"--basetemp={tmp_path / 'inner-pytest'}"],
                           cwd=clone, env=dict(env, CI="true"), capture_output=True, text=True, timeout=2400)
    out = tests.stdout
    assert tests.returncode == 0, out[-6000:] + "\n--- stderr ---\n" + tests.stderr[-1500:]
    m = re.search(r"^(\d+) passed", out, re.M)
    assert m and int(m.group(1)) >= 12, out[-3000:]
    assert not re.search(r"\b(failed|error|errors|skipped)\b", out.splitlines()[-1]), out[-2000:]
    print(f"fresh clone: install + golden parity subset in {time.monotonic() - t0:.0f} s")

    # 2. the service command
    port = free_port()
    log = open(tmp_path / "service.log", "w+")
    t0 = time.monotonic()
    proc = subprocess.Popen(["bin/run-service", "--preset", "tiny", "--port", str(port)], cwd=clone, env=env,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        def started():
            log.flush()
            text = (tmp_path / "service.log").read_text()
            if proc.poll() is not None:
                raise AssertionError(f"bin/run-service exited with {proc.returncode}:\n{text[-4000:]}")
            return re.search(r"SuctionBoard is running at (http://\S+?)/ ", text)

        m = wait_for(started, timeout=600, interval=0.5, what="the service to start")
        print(f"fresh clone: first page after {time.monotonic() - t0:.0f} s")
        url = m.group(1)
        text = (tmp_path / "service.log").read_text()
        assert re.search(r"admin token: \S{20,}", text)
        assert httpx.get(f"{url}/api/v1/health", timeout=10).status_code == 200
        # the page is up before the demo data: the benchmark is generated and registered in the background
        assert 'id="setup-banner"' in httpx.get(f"{url}/", timeout=10).text
        m_bench = re.search(r"\(leaderboard: http://\S+/leaderboard/(\S+)\)", text)
        assert m_bench, text[-2000:]
        bench = m_bench.group(1)
        stages = set()

        def set_up():
            s = httpx.get(f"{url}/api/v1/setup", timeout=10).json()
            stages.add(s["stage"])
            assert s["stage"] != "failed", s
            return s["stage"] == "done"

        wait_for(set_up, timeout=900, interval=1.0, what="the background set-up")
        assert "done" in stages and stages <= {"generating", "registering", "baselines", "evaluating", "done"}
        assert bench in [b["name"] for b in httpx.get(f"{url}/api/v1/benchmarks", timeout=10).json()]
        assert httpx.get(f"{url}/leaderboard/{bench}", timeout=10).status_code == 200

        def populated():
            rows = httpx.get(f"{url}/api/v1/leaderboards/{bench}", timeout=10).json()["rows"]
            return len(rows) >= 3 and all(r["is_baseline"] for r in rows) and rows

        rows = wait_for(populated, timeout=600, interval=2.0, what="the baselines on the leaderboard")
        names = {r["method_name"] for r in rows}
        assert any("Normal-STD" in n for n in names) and any("oracle" in n.lower() for n in names)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                raise AssertionError("Ctrl-C did not stop bin/run-service within 60 s") from None
        log.close()
    # nothing it started keeps running
    time.sleep(1)
    leftover = subprocess.run(["pgrep", "-f", str(clone)], capture_output=True, text=True).stdout.split()
    for pid in leftover:
        os.kill(int(pid), signal.SIGKILL)
    assert not leftover, f"processes left running after Ctrl-C: {leftover}"
