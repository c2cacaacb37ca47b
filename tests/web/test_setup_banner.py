"""The demo's background set-up (``suctionboard up``) is shown on every page: a banner with the
stage and a progress bar while it runs, gone when it is done; ``GET /api/v1/setup`` serves the
status file and nothing else. Real app on SQLite, real Chromium."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.setup_status import read_status, status_path, write_status
from tests.web.conftest import ServerThread, screenshot, wait_until

pytestmark = [pytest.mark.browser]


@pytest.fixture
def site(tmp_path: Path):  # type: ignore[no-untyped-def]
    from server import db
    from server.main import create_app
    from server.settings import Settings

    settings = Settings(data_dir=tmp_path / "var", database_url=f"sqlite:///{tmp_path / 'sb.db'}",
                        broker_url="memory://")
    (tmp_path / "var").mkdir()
    db.upgrade(settings.database_url)
    with ServerThread(create_app(settings)) as server:
        server.data_dir = settings.data_dir  # type: ignore[attr-defined]
        yield server
    db.dispose_engines()


def test_status_file_round_trip_and_garbage(tmp_path: Path) -> None:
    assert read_status(tmp_path)["stage"] == "none"
    write_status(tmp_path, "baselines", "Random [kinect]", 2, 6, benchmark="b")
    s = read_status(tmp_path)
    assert (s["stage"], s["message"], s["done"], s["total"], s["benchmark"]) == ("baselines", "Random [kinect]", 2, 6, "b")
    status_path(tmp_path).write_text(json.dumps({"stage": "rm -rf", "secret": "x"}))
    assert read_status(tmp_path)["stage"] == "none" and "secret" not in read_status(tmp_path)
    status_path(tmp_path).write_bytes(b"\xff" * 10)
    assert read_status(tmp_path)["stage"] == "none"
    with pytest.raises(ValueError):
        write_status(tmp_path, "bogus", "")


def test_banner_follows_the_setup_and_disappears_when_done(site, page) -> None:  # type: ignore[no-untyped-def]
    import httpx

    assert httpx.get(f"{site.url}/api/v1/setup").json()["stage"] == "none"
    page.goto(f"{site.url}/")
    page.wait_for_timeout(500)
    assert page.locator("#setup-banner").is_hidden()

    write_status(site.data_dir, "generating", "rendering scenes", 3, 11, benchmark="suctionboard-synth-mini")
    page.goto(f"{site.url}/")
    banner = page.locator("#setup-banner")
    banner.wait_for(state="visible", timeout=10_000)
    assert "Generating the synthetic benchmark (3/11): rendering scenes" in banner.inner_text()
    assert page.locator("#setup-banner progress").get_attribute("value") == "3"
    screenshot(page, "setup-banner")

    write_status(site.data_dir, "evaluating", "", 4, 6, benchmark="suctionboard-synth-mini")
    wait_until(page, "document.querySelector('#setup-banner .setup-text').textContent.includes('4/6')",
                timeout=10_000)
    assert "Evaluating the baseline entries" in banner.inner_text()

    write_status(site.data_dir, "done", "6 baseline entries evaluated", benchmark="suctionboard-synth-mini")
    banner.wait_for(state="hidden", timeout=10_000)
