"""Accounts in real Chromium: the real app on SQLite, a real ``redis-server`` and Celery worker.

A newcomer signs up, waits for approval, an admin approves in the console, the newcomer logs in,
creates a token, uploads through the page with the session (no token pasted), sees the result and
the leaderboard row, edits it, submits again with ``suctionboard submit`` and the new token (another
leaderboard row), and logs out. A second test runs
the admin console (no worker needed): benchmarks, detail level, users, password reset, audit log,
and shows the browser's own CSRF refusal."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from tests.fixtures.services import service_env
from tests.web.conftest import LAPTOP, ServerThread, screenshot, wait_until
from tests.web.test_e2e_browser import FINISH_TIMEOUT_MS, zip_tree

pytestmark = [pytest.mark.browser]
ADMIN_PASSWORD = "admin password 123"
FAST = {"password_hash_time_cost": 1, "password_hash_memory_kib": 1024, "password_hash_parallelism": 1}


def _site(tmp_path: Path, tiny_dataset: Path | None, **values: Any):  # type: ignore[no-untyped-def]
    from server import db
    from server.benchmarks import register_benchmark
    from server.models import User
    from server.passwords import hash_password
    from server.settings import Settings

    values = {"data_dir": tmp_path / "var", "database_url": f"sqlite:///{tmp_path / 'sb.db'}", **FAST, **values}
    (tmp_path / "var").mkdir(exist_ok=True)
    settings = Settings(**values)
    db.upgrade(settings.database_url)
    with db.session_scope(settings) as s:
        if tiny_dataset is not None:
            register_benchmark(s, "tiny", tiny_dataset, detail_level="per_scene")
        s.add(User(name="root", is_admin=True, password_hash=hash_password(ADMIN_PASSWORD, settings)))
    return settings, values


def _login(page, base: str, name: str, password: str) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{base}/login")
    page.fill("#login-name", name)
    page.fill("#login-password", password)
    page.click("#login-submit")
    page.wait_for_selector("#logout")


@pytest.mark.e2e
def test_signup_approval_token_upload_result_logout(tmp_path: Path, tiny_dataset: Path, tiny_submission: Path,  # type: ignore[no-untyped-def]
                                                    redis_url: str, worker_factory, browser, capsys) -> None:
    from server import db
    from server.main import create_app
    from suctionboard.cli import main

    settings, values = _site(tmp_path, tiny_dataset, broker_url=redis_url, bootstrap_samples=200,
                             task_soft_time_limit=120, task_time_limit=180)
    worker_factory(service_env(values), concurrency=1)
    archive = zip_tree(tiny_submission, tmp_path / "normal-std.zip")
    newcomer = browser.new_context(viewport=LAPTOP)
    admin_ctx = browser.new_context(viewport=LAPTOP)
    errors: list[str] = []
    try:
        with ServerThread(create_app(settings)) as server:
            page, admin = newcomer.new_page(), admin_ctx.new_page()
            for p in (page, admin):
                p.on("pageerror", lambda exc: errors.append(str(exc)))
            # 1. sign up: the account waits for approval
            page.goto(f"{server.url}/signup")
            page.fill("#signup-name", "carol")
            page.fill("#signup-email", "carol@example.org")
            page.fill("#signup-password", "carol's long password")
            page.click("#signup-submit")
            page.wait_for_selector('#signup-result[data-active="false"]')
            assert "approve" in page.locator("#signup-result").inner_text()
            page.goto(f"{server.url}/login")
            page.fill("#login-name", "carol")
            page.fill("#login-password", "carol's long password")
            page.click("#login-submit")
            wait_until(page, "document.getElementById('login-result').textContent.includes('approval')")
            # 2. the admin approves in the console
            _login(admin, server.url, "root", ADMIN_PASSWORD)
            admin.goto(f"{server.url}/admin")
            admin.click('#users tbody tr[data-user="carol"][data-state="pending"] button.approve')
            admin.wait_for_selector('#users tbody tr[data-user="carol"][data-state="active"]')
            admin.wait_for_selector('#audit tbody tr[data-action="user.approve"]')
            screenshot(admin, "accounts-admin-approved")
            # 3. log in, create a token (secret shown once)
            _login(page, server.url, "carol", "carol's long password")
            assert page.locator("#nav-account").inner_text() == "carol"
            assert page.locator("#nav-admin").count() == 0
            cookies = {c["name"]: c for c in newcomer.cookies()}
            assert cookies["sb_session"]["httpOnly"] and cookies["sb_session"]["sameSite"] == "Lax"
            assert page.evaluate("document.cookie").find("sb_session") < 0  # not readable by scripts
            page.goto(f"{server.url}/account")
            page.fill("#token-name", "workstation")
            page.click("#token-create")
            page.wait_for_selector("#token-secret-box:not([hidden])")
            token = page.locator("#token-secret").inner_text()
            assert token.startswith("sb_")
            row = page.locator("#tokens tbody tr").first
            assert "workstation" in row.inner_text() and token[:10] in row.inner_text()
            assert row.locator(".last-used").inner_text() == "never"
            page.reload()
            assert page.locator("#token-secret").inner_text() == ""  # never shown again
            screenshot(page, "accounts-token-created")
            # 4. upload through the page with the session (no token pasted), see the result
            page.goto(f"{server.url}/submit")
            assert "Logged in as" in page.locator("#session-note").inner_text()
            page.wait_for_selector('#up-benchmark option[value="tiny"]', state="attached")
            page.select_option("#up-camera", "realsense")
            page.fill("#up-method", "Carol's method")
            page.set_input_files("#up-file", str(archive))
            page.click("#up-submit")
            page.wait_for_url(re.compile(r"/submissions/\d+$"), timeout=30_000)
            sid = int(page.url.rsplit("/", 1)[1])
            page.wait_for_selector('#sub-status[data-status="finished"], #sub-status[data-status="failed"]', timeout=FINISH_TIMEOUT_MS)
            assert page.locator("#sub-status").inner_text() == "finished", page.locator("#sub-reason").inner_text()
            ap = page.locator('#res-table tbody tr[data-split="all"] td').first.inner_text().split()[0]
            assert float(ap) > 0
            page.click("#edit-card summary")  # PATCH with the session
            page.fill("#ed-description", "edited in the browser")
            page.click("#ed-save")
            wait_until(page, "document.getElementById('ed-result').textContent === 'Saved.'")
            page.goto(f"{server.url}/my-submissions")
            page.locator(f'#mine tbody tr[data-submission="{sid}"][data-status="finished"]').wait_for()
            page.goto(f"{server.url}/leaderboard/tiny")
            lb_row = page.locator(f'#leaderboard tbody tr[data-submission="{sid}"]')
            lb_row.wait_for(timeout=15_000)
            assert "Carol's method" in lb_row.inner_text()
            # 5. the token works with the CLI: status, then `suctionboard submit` onto the leaderboard
            capsys.readouterr()
            assert main(["status", str(sid), "--server", server.url, "--token", token, "--json"]) == 0
            shown = json.loads(capsys.readouterr().out)
            assert shown["owner"] == "carol" and shown["description"] == "edited in the browser"
            rc = main(["submit", "--server", server.url, "--token", token, "--benchmark", "tiny", "--camera", "realsense",
                       "--dump", str(tiny_submission), "--method", "Carol CLI", "--wait", "--json", "--timeout", "180"])
            cli_sub = json.loads(capsys.readouterr().out)
            assert rc == 0 and cli_sub["status"] == "finished" and cli_sub["owner"] == "carol"
            page.goto(f"{server.url}/leaderboard/tiny")
            cli_row = page.locator(f'#leaderboard tbody tr[data-submission="{cli_sub["id"]}"]')
            cli_row.wait_for(timeout=15_000)
            assert "Carol CLI" in cli_row.inner_text()
            page.goto(f"{server.url}/account")
            wait_until(page, "document.querySelector('#tokens tbody tr .last-used')?.textContent.includes('UTC')")
            # 6. log out: the session is gone
            page.click("#logout")
            page.wait_for_selector("#nav-login")
            page.goto(f"{server.url}/account")
            assert page.url.startswith(f"{server.url}/login")
            assert "sb_session" not in {c["name"] for c in newcomer.cookies()}
            screenshot(page, "accounts-logged-out")
    finally:
        newcomer.close()
        admin_ctx.close()
        db.dispose_engines()
    assert not errors, errors


def test_admin_console_flows_and_csrf(tmp_path: Path, browser) -> None:  # type: ignore[no-untyped-def]
    from server import db
    from server.main import create_app
    from server.models import User
    from server.passwords import hash_password

    settings, _ = _site(tmp_path, None, broker_url="memory://")
    with db.session_scope(settings) as s:
        s.add(User(name="mallory", email="m@example.org", password_hash=hash_password("mallory's password", settings)))
    ds = tmp_path / "dataset"
    ds.mkdir()
    (ds / "benchmark.json").write_text(json.dumps({
        "name": "web", "version": "1", "cameras": ["realsense", "kinect"], "views_per_scene": 2, "gt_sha256": "ab" * 32,
        "splits": {"train": [0], "test_seen": [100, 101], "test_novel": [160]}}))
    app = create_app(settings)
    app.state.enqueuer = lambda sid, run: None
    ctx = browser.new_context(viewport=LAPTOP)
    errors: list[str] = []
    try:
        with ServerThread(app) as server:
            page = ctx.new_page()
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.on("dialog", lambda d: d.accept(""))  # confirm() yes, prompt() empty: generate a password
            _login(page, server.url, "root", ADMIN_PASSWORD)
            page.goto(f"{server.url}/admin")
            page.wait_for_selector('#users tbody tr[data-user="mallory"]')
            # benchmarks: register from a server path, set the detail level, bulk rerun
            page.fill("#bench-name", "web")
            page.fill("#bench-root", str(ds))
            page.click("#bench-register")
            page.wait_for_selector('#benchmarks tbody tr[data-benchmark="web"][data-level="per_scene"]')
            page.select_option('#benchmarks tr[data-benchmark="web"] select.level', "full")
            page.click('#benchmarks tr[data-benchmark="web"] button.set-level')
            page.wait_for_selector('#benchmarks tbody tr[data-benchmark="web"][data-level="full"]')
            page.click('#benchmarks tr[data-benchmark="web"] button.bulk-rerun')
            page.wait_for_selector('#audit tbody tr[data-action="benchmark.rerun"]')
            # users: make admin, remove admin, disable, reset password
            row = '#users tbody tr[data-user="mallory"]'
            page.click(f"{row} button.promote")
            page.wait_for_selector(f'{row}[data-admin="true"]')
            page.click(f"{row} button.demote")
            page.wait_for_selector(f'{row}[data-admin="false"]')
            page.click(f"{row} button.disable")
            page.wait_for_selector(f'{row}[data-state="disabled"]')
            page.click(f"{row} button.reset")
            page.wait_for_selector("#reset-password")
            generated = page.locator("#reset-password").inner_text()
            page.wait_for_selector('#audit tbody tr[data-action="user.reset_password"]')
            assert len(generated) >= 10
            actions = page.locator("#audit tbody tr").evaluate_all("rows => rows.map(r => r.dataset.action)")
            assert actions == ["user.reset_password", "user.disable", "user.remove_admin", "user.make_admin",
                               "benchmark.rerun", "benchmark.detail_level", "benchmark.register"]
            screenshot(page, "accounts-admin-console")
            # the audit log: a user's 60 entries are a page and a bit; the admin's stay one filter away
            from sqlalchemy import select

            from server import audit

            with db.session_scope(settings) as s:
                mallory = s.scalar(select(User).where(User.name == "mallory"))
                for i in range(60):
                    audit.record(s, mallory, "submission.pin", f"submission:{i}")
            page.select_option("#audit-by", "users")
            page.click("#audit-filter button[type=submit]")
            wait_until(page, "document.querySelector('#audit-page').textContent === '1–50 of 60'")
            assert page.locator("#audit tbody tr").count() == 50 and page.is_disabled("#audit-prev")
            page.click("#audit-next")
            wait_until(page, "document.querySelector('#audit-page').textContent === '51–60 of 60'")
            assert page.is_disabled("#audit-next")
            page.select_option("#audit-by", "admins")
            page.fill("#audit-action", "benchmark.")
            page.click("#audit-filter button[type=submit]")
            wait_until(page, "document.querySelector('#audit-page').textContent === '1–3 of 3'")
            actions = page.locator("#audit tbody tr").evaluate_all("rows => rows.map(r => r.dataset.action)")
            assert actions == ["benchmark.rerun", "benchmark.detail_level", "benchmark.register"]
            # a cookie-authenticated request without the CSRF header is refused, with it accepted
            status = page.evaluate("""async () => (await fetch('/api/v1/me/tokens', {method: 'POST',
                headers: {'Content-Type': 'application/json'}, body: JSON.stringify({name: 'forged'})})).status""")
            assert status == 403
            status = page.evaluate("""async () => (await fetch('/api/v1/me/tokens', {method: 'POST',
                headers: {'Content-Type': 'application/json', 'X-CSRF-Token': SB.csrf()},
                body: JSON.stringify({name: 'real'})})).status""")
            assert status == 201
            # session expiry: the page falls back to the login
            import datetime as dt

            from server.models import WebSession

            with db.session_scope(settings) as s:
                for row in s.query(WebSession).all():
                    row.expires_at = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)
            page.goto(f"{server.url}/admin")
            assert page.url == f"{server.url}/login?next=/admin"
            assert page.locator("#nav-login").count() == 1
        with db.session_scope(settings) as s:
            m = s.query(User).filter_by(name="mallory").one()
            assert m.is_disabled and not m.is_admin
            from server.passwords import verify_password

            assert verify_password(m.password_hash, generated, settings)
    finally:
        ctx.close()
        db.dispose_engines()
    assert not errors, errors
