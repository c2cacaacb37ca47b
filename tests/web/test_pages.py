"""The web pages in real headless Chromium against the fake API (``tests/web/fake_api.py``)."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluator import protocol as P
from tests.web.conftest import PHONE, ServerThread, screenshot, wait_until
from tests.web.fake_api import BENCHMARK, TOKEN, FakeApi, StaticLookup, build_app, write_view_images
from web.access import BenchmarkInfo

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    root = tmp_path_factory.mktemp("webdata")
    write_view_images(root, 0, "realsense", 0)
    write_view_images(root, 100, "realsense", 0)
    bench = BenchmarkInfo(BENCHMARK, str(root), "per_scene", ("realsense", "kinect"), {"test_seen": [100]})
    state = FakeApi()
    with ServerThread(build_app(state, StaticLookup({BENCHMARK: bench}))) as server:
        server.state = state  # type: ignore[attr-defined]
        yield server


def method_order(page) -> list[str]:  # type: ignore[no-untyped-def]
    return page.locator("#leaderboard tbody td.method .method-name").all_inner_texts()


def metric_values(page, name: str) -> list[float]:  # type: ignore[no-untyped-def]
    return [float(v) for v in page.locator(f'#leaderboard tbody td[data-metric="{name}"]').evaluate_all(
        "els => els.map(e => e.dataset.value)")]


def test_leaderboard_sorts_switches_camera_and_split(site, page) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{site.url}/leaderboard/{BENCHMARK}")
    page.wait_for_selector("#leaderboard tbody tr[data-submission]")
    assert method_order(page) == ["DeepSuction", "Normal-STD", "RandomSuction"]
    ap = metric_values(page, "AP")
    assert ap == sorted(ap, reverse=True) and ap[0] > 0
    assert page.locator('th[data-col="AP"]').get_attribute("aria-sort") == "descending"
    # baseline marked, paper + code links, CI next to AP, date and evaluator version
    baseline = page.locator("tr.baseline")
    assert baseline.count() == 1 and "★" in baseline.inner_text()
    assert baseline.locator(".method-name").get_attribute("href") == "https://arxiv.org/abs/2103.12311"
    assert baseline.locator("a.links", has_text="[code]").get_attribute("href").startswith("https://github.com/")
    assert re.search(r"\[\d+\.\d\d, \d+\.\d\d\]", baseline.locator('td[data-metric="AP"] .ci').inner_text())
    assert "2026-12-01" in baseline.inner_text() and "0.1.0" in baseline.inner_text()
    assert "AP0.8" in page.locator("#metrics-title + p + ul").inner_text().replace(" ", "")
    screenshot(page, "leaderboard")

    # sort ascending by clicking the same header, with the keyboard
    page.locator('button.sort[data-sort="AP"]').focus()
    page.keyboard.press("Enter")
    wait_until(page, "document.querySelector('th[data-col=\"AP\"]').getAttribute('aria-sort') === 'ascending'")
    assert method_order(page) == ["RandomSuction", "Normal-STD", "DeepSuction"]
    assert "order=asc" in page.url and "sort=AP" in page.url
    # another column: descending first
    page.click('button.sort[data-sort="AP_top1_0.8"]')  # the server sorts: aria-sort follows the rows shown
    wait_until(page, "document.querySelector('th[data-col=\"AP_top1_0.8\"]').getAttribute('aria-sort') === 'descending'")
    vals = metric_values(page, "AP_top1_0.8")
    assert vals == sorted(vals, reverse=True)
    assert page.locator('th[data-col="AP"]').get_attribute("aria-sort") is None

    # camera switch
    page.click('#lb-cameras button[data-camera="kinect"]')
    wait_until(page, "document.querySelector('#lb-status').textContent.includes('kinect')")
    assert sorted(method_order(page)) == ["KinectNet", "Normal-STD"]
    assert page.locator('#lb-cameras button[data-camera="kinect"]').get_attribute("aria-pressed") == "true"
    csv_href = page.locator("#lb-csv").get_attribute("href")
    assert "camera=kinect" in csv_href and "format=csv" in csv_href
    csv_text = page.request.get(site.url + csv_href).text()
    assert csv_text.splitlines()[0].startswith("rank,method_name,AP") and "KinectNet" in csv_text

    # split tabs: values change to the novel split's, arrow keys move between tabs
    page.click('#lb-cameras button[data-camera="realsense"]')
    wait_until(page, "document.querySelector('#lb-status').textContent.includes('realsense')")
    page.click('button.sort[data-sort="AP"]')
    wait_until(page, "document.querySelector('th[data-col=\"AP\"]').getAttribute('aria-sort') === 'descending'")
    all_ap = metric_values(page, "AP")
    page.click('#lb-splits button[data-split="test_novel"]')
    wait_until(page, "document.querySelector('#lb-status').textContent.includes('test_novel')")
    novel_ap = metric_values(page, "AP")
    assert len(novel_ap) == 3 and all(n < a for n, a in zip(novel_ap, all_ap))
    page.keyboard.press("ArrowLeft")
    wait_until(page, "document.querySelector('#lb-status').textContent.includes('test_similar')")
    assert page.locator('#lb-splits button[data-split="test_similar"]').get_attribute("aria-selected") == "true"
    screenshot(page, "leaderboard-similar")


def test_leaderboard_fits_a_phone(site, browser) -> None:  # type: ignore[no-untyped-def]
    ctx = browser.new_context(viewport=PHONE, is_mobile=True)
    pg = ctx.new_page()
    pg.goto(f"{site.url}/")
    pg.wait_for_selector("#leaderboard tbody tr[data-submission]")
    overflow = pg.evaluate("document.documentElement.scrollWidth - window.innerWidth")
    assert overflow <= 1, f"page is {overflow}px wider than the phone"
    screenshot(pg, "leaderboard-phone")
    ctx.close()


def test_submission_page_live_progress_and_plots(site, page) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{site.url}/submissions/7")
    page.evaluate("window.__noReload = true")
    seen: set[int] = set()
    statuses: set[str] = set()
    for _ in range(200):
        statuses.add(page.locator("#sub-status").inner_text())
        seen.add(int(page.locator("#sub-progress").evaluate("e => e.value")))
        if "finished" in statuses:
            break
        page.wait_for_timeout(100)
    assert "finished" in statuses and {"running", "queued"} <= statuses, statuses
    assert len(seen) >= 3, f"progress bar did not move: {seen}"
    assert page.evaluate("window.__noReload") is True  # updated without reloading
    assert page.locator("#sub-progress-text").inner_text() == "4 / 4 scenes"
    # plots rendered with data
    pk = page.locator("#plot-pk svg[data-kind=lines] path.series")
    assert pk.count() == 4 and {pk.nth(i).get_attribute("data-n") for i in range(4)} == {"50"}
    ap = page.locator("#plot-ap svg path.series")
    assert ap.count() == 2 and ap.first.get_attribute("data-n") == "4"
    assert page.locator("#plot-fail svg rect.bar").count() == 5
    bars = page.locator("#plot-scenes svg rect.bar")
    assert bars.count() == 4 and all(float(bars.nth(i).get_attribute("height")) > 0 for i in range(4))
    assert page.locator("#res-table tbody tr").count() == 4
    assert page.locator("#inspect-links").is_hidden()  # detail level per_scene: no 3-D view of test scenes
    # the facts the scripts use come from Python, as window.SB
    facts = page.evaluate("[window.SB === SB, SB.metrics, SB.thresholds, SB.terminal, SB.paperMetrics, "
                          "SB.failures.map((f) => f[0]), 'THRESHOLDS' in SB, 'TERMINAL' in SB, 'PAPER_METRICS' in SB]")
    assert facts == [True, list(P.METRIC_NAMES), list(P.THRESHOLDS), ["finished", "failed", "cancelled"],
                     list(P.PAPER_METRICS), [*reversed(P.OUTCOMES), P.NO_SUCTION], False, False, False]
    assert f"threshold {P.THRESHOLDS[0]}" in page.locator("#plot-fail").locator("xpath=..").inner_text()
    screenshot(page, "submission-finished")
    # split tab filters the per-scene bars
    page.click('#res-splits button[data-split="test_seen"]')
    assert page.locator("#plot-scenes svg rect.bar").count() == 2


def test_failed_submission_shows_validation_report(site, page) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{site.url}/submissions/6")
    page.wait_for_selector('#sub-status[data-status="failed"]')
    assert "3 missing view files" in page.locator("#sub-reason").inner_text()
    report = page.locator("#validation-card")
    assert report.is_visible()
    assert "test_novel/scene_0160/realsense/suction/0000.npz" in report.inner_text()
    assert "(3 cases)" in report.locator('.finding[data-code="missing_files"]').inner_text()
    assert page.locator("#results-card").is_hidden()
    screenshot(page, "submission-failed")


def _archive(tmp_path: Path) -> Path:
    path = tmp_path / "preds.zip"
    rng = np.random.default_rng(0)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        for v in range(4):
            zf.writestr(f"test_seen/scene_0100/realsense/suction/{v:04d}.npy", rng.random((40000, 7)).tobytes())
    return path


def test_upload_form_progress_and_follow(site, page, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    archive = _archive(tmp_path)
    page.add_init_script("""
      const send = XMLHttpRequest.prototype.send;
      XMLHttpRequest.prototype.send = function (body) {
        this.upload.addEventListener('progress', (e) => {
          const seen = JSON.parse(sessionStorage.getItem('uploadProgress') || '[]');
          seen.push([e.loaded, e.total]); sessionStorage.setItem('uploadProgress', JSON.stringify(seen));
        });
        return send.call(this, body);
      };""")
    page.goto(f"{site.url}/submit")
    page.wait_for_selector(f'#up-benchmark option[value="{BENCHMARK}"]', state="attached")
    page.fill("#up-method", "MyNet")
    page.fill("#up-paper", "https://example.org/mynet")
    page.set_input_files("#up-file", str(archive))
    page.click("#up-submit")  # no token yet -> refused with a message
    assert "token" in page.locator("#up-result").inner_text().lower()
    page.fill("#token-input", TOKEN)
    page.click("#token-form button[type=submit]")
    assert page.locator("#token-state").inner_text() == "token stored"
    page.select_option("#up-camera", "realsense")
    screenshot(page, "upload")
    page.click("#up-submit")
    page.wait_for_url(re.compile(r"/submissions/\d+$"), timeout=15000)
    sid = int(page.url.rsplit("/", 1)[1])
    progress = page.evaluate("JSON.parse(sessionStorage.getItem('uploadProgress') || '[]')")
    assert progress and progress[-1][0] == progress[-1][1] >= archive.stat().st_size
    upload = next(u for u in site.state.uploads if u["id"] == sid)
    assert upload["size"] == archive.stat().st_size and upload["filename"] == "preds.zip"
    assert upload["fields"]["method_name"] == "MyNet" and upload["fields"]["benchmark"] == BENCHMARK
    assert upload["fields"]["paper_url"] == "https://example.org/mynet" and upload["fields"]["is_public"] == "true"
    page.wait_for_selector('#sub-status[data-status="finished"]', timeout=20000)
    assert page.locator("#plot-pk svg path.series").count() == 4

    page.goto(f"{site.url}/my-submissions")
    row = page.locator(f'#mine tbody tr[data-submission="{sid}"]')
    row.wait_for()
    assert "MyNet" in row.inner_text() and row.get_attribute("data-status") == "finished"
    # AP from the list's summary (the Results model's "all" split), as a percentage
    assert re.fullmatch(r"\d+\.\d\d", row.locator("td.col-ap").inner_text()), row.inner_text()
    assert page.locator("#mine tbody tr").count() >= 3  # alice's submissions only
    assert "bob" not in page.locator("#mine").inner_text()
    screenshot(page, "my-submissions")
    page.click("#token-clear")
    wait_until(page, "document.querySelector('#mine-status').textContent.includes('Paste your API token')")


def test_view3d_renders_rotates_and_respects_detail_level(site, page) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{site.url}/view3d?benchmark={BENCHMARK}&scene=0&camera=realsense&view=0")
    wait_until(page, "Number(document.getElementById('v3-canvas').dataset.points || 0) > 1000")
    assert "(train)" in page.locator("#v3-status").inner_text()
    canvas = page.locator("#v3-canvas")
    canvas.focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    assert float(canvas.get_attribute("data-yaw")) == pytest.approx(0.2)
    page.keyboard.press("+")
    assert float(canvas.get_attribute("data-zoom")) > 1
    box = canvas.bounding_box()
    page.mouse.move(box["x"] + 100, box["y"] + 100)
    page.mouse.down()
    page.mouse.move(box["x"] + 100, box["y"] + 160)
    page.mouse.up()
    assert float(canvas.get_attribute("data-pitch")) > 0.3
    screenshot(page, "view3d")
    page.keyboard.press("0")
    assert float(canvas.get_attribute("data-yaw")) == 0
    # a hidden test scene on a per_scene benchmark is refused
    page.fill("#v3-scene", "100")
    page.click("#v3-form button[type=submit]")
    wait_until(page, "document.getElementById('v3-status').classList.contains('error')")
    assert "hidden test scene" in page.locator("#v3-status").inner_text()


@pytest.mark.parametrize("path", ["/submissions/7", "/submit", "/my-submissions", "/view3d"])
def test_other_pages_fit_a_phone(site, browser, path: str) -> None:  # type: ignore[no-untyped-def]
    ctx = browser.new_context(viewport=PHONE, is_mobile=True)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.add_init_script(f"localStorage.setItem('suctionboard.token', '{TOKEN}')")
    pg.goto(site.url + path)
    pg.wait_for_load_state("networkidle")
    pg.wait_for_timeout(300)
    overflow = pg.evaluate("document.documentElement.scrollWidth - window.innerWidth")
    assert overflow <= 1, f"{path} is {overflow}px wider than the phone"
    screenshot(pg, "phone" + path.replace("/", "-"))
    ctx.close()
    assert not errors, errors


def test_keyboard_reaches_every_control_with_a_visible_focus(site, page) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{site.url}/leaderboard/{BENCHMARK}")
    page.wait_for_selector("#leaderboard tbody tr[data-submission]")
    reached = []
    for _ in range(40):
        page.keyboard.press("Tab")
        info = page.evaluate("""() => { const e = document.activeElement;
            const s = getComputedStyle(e); return [e.tagName, e.textContent.trim().slice(0, 20), s.outlineStyle]; }""")
        reached.append(info)
    tags = {t for t, _, _ in reached}
    texts = {x for _, x, _ in reached}
    assert "BUTTON" in tags and "SELECT" in tags and "A" in tags
    assert {"RealSense", "All test", "AP"} <= texts
    controls = [r for r in reached if r[0] != "BODY"]  # focus leaves the page once per cycle
    assert all(outline != "none" for _, _, outline in controls), f"focused control without an outline: {controls}"


def test_owner_cancels_a_queued_submission(site, page) -> None:  # type: ignore[no-untyped-def]
    page.add_init_script(f"localStorage.setItem('suctionboard.token', '{TOKEN}')")
    page.goto(f"{site.url}/submissions/8")
    page.wait_for_selector('#sub-status[data-status="queued"]')
    page.on("dialog", lambda d: d.accept())
    page.click("#sub-cancel")
    page.wait_for_selector('#sub-status[data-status="cancelled"]')
    assert "cancelled by alice" in page.locator("#sub-reason").inner_text()
    assert page.locator("#sub-cancel").is_hidden()
