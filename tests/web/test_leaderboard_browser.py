"""The leaderboard page in Chromium against the real app (``server.main.create_app``) on SQLite:
it states the rule, shows the server's shared ranks, re-sorting never swaps the submission a
method shows, and the owner's pin (through the real API) does."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest

from evaluator.protocol import PAPER_METRICS, THRESHOLDS
from server.leaderboard import RULE
from tests.server.helpers import BENCH, make_settings, seed
from tests.server.leaderboard_helpers import add
from tests.web.conftest import ServerThread, screenshot, wait_until

pytestmark = pytest.mark.browser


@pytest.fixture
def board_site(tmp_path: Path):  # type: ignore[no-untyped-def]
    from server import db
    from server.main import create_app

    settings = make_settings(f"sqlite:///{tmp_path / 'sb.db'}", tmp_path)
    db.upgrade(settings.database_url)
    tokens = seed(settings)
    ids = {
        "A": add(settings, method="Net", ap=0.50, ap08=0.30),  # alice's best AP
        "B": add(settings, method="Net", ap=0.45, ap08=0.40),  # alice's best AP_0.8 (same method)
        "C": add(settings, who="bob", method="Other", ap=0.47, ap08=0.35),
        "D": add(settings, who="bob", method="Tie", ap=0.47, ap08=0.20),  # same AP as C
    }
    with ServerThread(create_app(settings)) as server:
        server.ids, server.tokens = ids, tokens  # type: ignore[attr-defined]
        yield server
    db.dispose_engines()


def rows_shown(page) -> list[tuple[str, int]]:  # type: ignore[no-untyped-def]
    """(rank text, submission id) of each row, top to bottom."""
    pairs = page.locator("#leaderboard tbody tr[data-submission]").evaluate_all(
        "trs => trs.map(t => [t.querySelector('td.rank').textContent, Number(t.dataset.submission)])")
    return [(rank, sid) for rank, sid in pairs]


def sort_by(page, column: str, direction: str) -> None:  # type: ignore[no-untyped-def]
    page.click(f'button.sort[data-sort="{column}"]')
    wait_until(page, f"document.querySelector('button.sort[data-sort=\"{column}\"]').closest('th')"
                      f".getAttribute('aria-sort') === '{direction}'")


def test_the_page_states_the_rule_ranks_ties_and_never_swaps_on_resort(board_site, page) -> None:  # type: ignore[no-untyped-def]
    ids: dict[str, Any] = board_site.ids
    A, B, C, D = ids["A"], ids["B"], ids["C"], ids["D"]
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{board_site.url}/leaderboard/{BENCH}")
    page.wait_for_selector("#leaderboard tbody tr[data-submission]")
    assert page.locator("#lb-rule").inner_text() == RULE
    # the columns and thresholds come from evaluator.protocol
    cols = page.locator("#leaderboard thead th.num").evaluate_all("ths => ths.map(t => t.dataset.col)")
    assert cols == list(PAPER_METRICS)
    assert ", ".join(f"{t:g}" for t in THRESHOLDS) in page.locator("#metrics-title + p + ul").inner_text()

    assert rows_shown(page) == [("1", A), ("2", C), ("2", D)]  # C and D share rank 2
    sort_by(page, "AP_0.8", "descending")
    assert rows_shown(page) == [("1", C), ("2", A), ("3", D)]  # reordered; alice's row is still A, not B
    sort_by(page, "AP_0.8", "ascending")
    assert rows_shown(page) == [("1", D), ("2", A), ("3", C)]
    sort_by(page, "method_name", "ascending")
    assert [sid for _, sid in rows_shown(page)] == [A, C, D]
    page.click('#lb-splits button[data-split="test_novel"]')
    wait_until(page, "document.querySelector('#lb-status').textContent.includes('test_novel')")
    assert {sid for _, sid in rows_shown(page)} == {A, C, D}
    assert page.locator(".pin-mark").count() == 0

    # the owner pins B through the API: the page shows B (marked), re-sorting still never swaps
    r = httpx.put(f"{board_site.url}/api/v1/submissions/{B}/pin",
                  headers={"Authorization": f"Bearer {board_site.tokens['alice']}"})
    assert r.status_code == 200, r.text
    page.goto(f"{board_site.url}/leaderboard/{BENCH}?sort=AP&order=desc")
    page.wait_for_selector(f'#leaderboard tbody tr[data-submission="{B}"]')
    assert rows_shown(page) == [("1", C), ("1", D), ("3", B)]
    assert page.locator(f'tr[data-submission="{B}"] .pin-mark').inner_text() == "pinned"
    assert page.locator(f'tr[data-submission="{B}"] td[data-metric="AP_0.8"]').inner_text().startswith("40.00")
    sort_by(page, "AP_0.8", "descending")
    assert rows_shown(page) == [("1", B), ("2", C), ("3", D)]
    screenshot(page, "leaderboard-pinned")
    csv_text = page.request.get(board_site.url + page.locator("#lb-csv").get_attribute("href")).text()
    assert [line.split(",")[1] for line in csv_text.splitlines()[1:]] == [str(B), str(C), str(D)]
    assert errors == []


def test_the_owner_pins_from_the_submission_page(board_site, browser) -> None:  # type: ignore[no-untyped-def]
    ids: dict[str, Any] = board_site.ids
    A, B = ids["A"], ids["B"]
    for who in ("bob", "alice"):
        ctx = browser.new_context()
        ctx.add_init_script(f"localStorage.setItem('suctionboard.token', '{board_site.tokens[who]}')")
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{board_site.url}/submissions/{B}")
        page.wait_for_selector('#sub-status[data-status="finished"]')
        if who == "bob":  # not the owner: no button
            page.wait_for_load_state("networkidle")
            assert page.locator("#pin-card").is_hidden()
            ctx.close()
            continue
        page.wait_for_selector("#pin-card:not([hidden])")
        assert page.locator("#sub-pin").inner_text() == "Pin to leaderboard"
        page.click("#sub-pin")
        wait_until(page, "document.getElementById('pin-result').textContent === 'Pinned.'")
        assert page.locator("#sub-pin").inner_text() == "Unpin from the leaderboard"
        screenshot(page, "submission-pinned")
        page.goto(f"{board_site.url}/leaderboard/{BENCH}")
        page.wait_for_selector(f'#leaderboard tbody tr[data-submission="{B}"] .pin-mark')
        assert page.locator(f'#leaderboard tbody tr[data-submission="{A}"]').count() == 0
        page.goto(f"{board_site.url}/submissions/{B}")  # the page knows it is pinned, and unpins
        page.wait_for_selector("#pin-card:not([hidden])")
        assert page.locator("#sub-pin").inner_text() == "Unpin from the leaderboard"
        page.click("#sub-pin")
        wait_until(page, "document.getElementById('pin-result').textContent === 'Unpinned.'")
        r = httpx.get(f"{board_site.url}/api/v1/leaderboards/{BENCH}")
        assert [row["submission_id"] for row in r.json()["rows"]][0] == A
        assert errors == []
        ctx.close()
