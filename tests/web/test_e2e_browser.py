"""End to end in Chromium: the real app (``server.main.create_app``) on SQLite, a real
``redis-server`` and a real Celery worker process (``tests/fixtures/services.py``), the synthetic
tiny benchmark. A baseline submission is uploaded through the form, followed to ``finished`` on
its page (plots drawn from the stored results), and found on the leaderboard."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path
from typing import Any

import pytest

from tests.fixtures.services import service_env
from tests.web.conftest import ServerThread, screenshot, wait_until

pytestmark = [pytest.mark.browser, pytest.mark.e2e]
FINISH_TIMEOUT_MS = 150_000


def zip_tree(src: Path, dest: Path) -> Path:
    with zipfile.ZipFile(dest, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(src.rglob("*.npz")):
            zf.write(path, path.relative_to(src).as_posix())
    return dest


@pytest.fixture
def live_site(tmp_path: Path, tiny_dataset: Path, redis_url: str, worker_factory):  # type: ignore[no-untyped-def]
    from server import db
    from server.benchmarks import register_benchmark
    from server.main import create_app
    from server.models import User
    from server.security import issue_token
    from server.settings import Settings

    values: dict[str, Any] = {
        "data_dir": tmp_path / "var", "database_url": f"sqlite:///{tmp_path / 'sb.db'}", "broker_url": redis_url,
        "bootstrap_samples": 200, "task_soft_time_limit": 120, "task_time_limit": 180,
    }
    (tmp_path / "var").mkdir()
    settings = Settings(**values)
    db.upgrade(settings.database_url)
    with db.session_scope(settings) as s:
        # level full: the page's curves, failure causes and intervals are all shown (what lower levels
        # withhold is tests/server/test_hidden_results.py's)
        register_benchmark(s, "tiny", tiny_dataset, detail_level="full")
        user = User(name="alice")
        s.add(user)
        s.flush()
        token = issue_token(s, user, settings)
    worker_factory(service_env(values), concurrency=1)
    with ServerThread(create_app(settings)) as server:
        server.token = token  # type: ignore[attr-defined]
        yield server
    db.dispose_engines()


def test_upload_through_the_form_reaches_finished_with_plots(live_site, page, tiny_submission: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    archive = zip_tree(tiny_submission, tmp_path / "normal-std.zip")
    page.goto(f"{live_site.url}/submit")
    page.wait_for_selector('#up-benchmark option[value="tiny"]', state="attached")
    page.fill("#token-input", live_site.token)
    page.click("#token-form button[type=submit]")
    page.select_option("#up-camera", "realsense")
    page.fill("#up-method", "Normal-STD (e2e)")
    page.fill("#up-code", "https://example.org/normal-std")
    page.set_input_files("#up-file", str(archive))
    page.click("#up-submit")
    page.wait_for_url(re.compile(r"/submissions/\d+$"), timeout=30_000)
    sid = int(page.url.rsplit("/", 1)[1])
    statuses: set[str] = set()
    page.expose_function("recordStatus", lambda s: statuses.add(s))
    page.evaluate("""() => new MutationObserver(() => window.recordStatus(document.getElementById('sub-status').textContent))
        .observe(document.getElementById('sub-status'), {childList: true, characterData: true, subtree: true})""")
    page.wait_for_selector('#sub-status[data-status="finished"], #sub-status[data-status="failed"]', timeout=FINISH_TIMEOUT_MS)
    assert page.locator("#sub-status").inner_text() == "finished", page.locator("#sub-reason").inner_text()
    done, total = re.match(r"(\d+) / (\d+) scenes", page.locator("#sub-progress-text").inner_text()).groups()
    assert done == total and int(total) == 3
    assert page.locator("#plot-pk svg path.series").count() == 4
    assert page.locator("#plot-pk svg path.series").first.get_attribute("data-n") == "50"
    assert page.locator("#plot-ap svg path.series").count() == 2
    labels = set(page.locator("#plot-fail svg rect.bar").evaluate_all("els => els.map(e => e.dataset.label)"))
    assert {"collided", "seal failed", "wrench failed", "below threshold", "success"} <= labels
    assert page.locator("#plot-scenes svg rect.bar").count() == 3  # per-scene AP (shown from per_scene on)
    ap_text = page.locator('#res-table tbody tr[data-split="all"] td').first.inner_text()
    assert float(ap_text.split()[0]) > 0
    screenshot(page, "e2e-submission-finished")

    page.goto(f"{live_site.url}/leaderboard/tiny")
    row = page.locator(f'#leaderboard tbody tr[data-submission="{sid}"]')
    row.wait_for(timeout=15_000)
    assert "Normal-STD (e2e)" in row.inner_text()
    assert row.locator('td[data-metric="AP"]').inner_text().split()[0] == ap_text.split()[0]
    assert row.locator('td[data-metric="AP"] .ci').count() == 1
    page.click('button.sort[data-sort="AP_0.8"]')
    wait_until(page, "document.querySelector('th[data-col=\"AP_0.8\"]').getAttribute('aria-sort') === 'descending'")
    page.click('#lb-cameras button[data-camera="kinect"]')
    wait_until(page, "document.querySelector('#lb-status').textContent.includes('kinect')")
    assert page.locator("#leaderboard tbody tr[data-submission]").count() == 0
    page.click('#lb-cameras button[data-camera="realsense"]')
    wait_until(page, "document.querySelector('#lb-status').textContent.includes('realsense')")
    csv = page.request.get(live_site.url + page.locator("#lb-csv").get_attribute("href"))
    assert csv.ok and "Normal-STD (e2e)" in csv.text() and "AP" in csv.text().splitlines()[0]
    screenshot(page, "e2e-leaderboard")

    page.goto(f"{live_site.url}/my-submissions")
    page.locator(f'#mine tbody tr[data-submission="{sid}"][data-status="finished"]').wait_for()
    ap_cell = page.locator(f'#mine tbody tr[data-submission="{sid}"] td.col-ap').inner_text()
    assert re.fullmatch(r"\d+\.\d\d", ap_cell), ap_cell  # the API's list summary (one Results model)
    page.goto(f"{live_site.url}/view3d?benchmark=tiny&scene=0&camera=realsense&view=0")
    wait_until(page, "Number(document.getElementById('v3-canvas').dataset.suctions || 0) > 0", timeout=30_000)
    assert page.locator("#v3-legend").inner_text().count("\n") >= 4  # outcome legend
    n = int(page.locator("#v3-canvas").get_attribute("data-suctions"))
    page.click("#v3-table-box summary")
    assert page.locator("#v3-table tbody tr").count() == n
    assert page.locator("#v3-table tbody tr[data-outcome=success]").count() >= 1
    screenshot(page, "e2e-view3d")
