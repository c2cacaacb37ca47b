"""``suctionboard admin set-password``: the first admin (made by ``create-user``) can log in on the web."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.settings import get_settings
from suctionboard.cli import main
from tests.server.accounts_helpers import FAST_HASHING


def test_create_user_then_set_password_then_web_login(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from server import db
    from server.main import create_app

    url = f"sqlite:///{tmp_path / 'cli.db'}"
    monkeypatch.setenv("SUCTIONBOARD_DATABASE_URL", url)
    monkeypatch.setenv("SUCTIONBOARD_DATA_DIR", str(tmp_path / "var"))
    for key, value in FAST_HASHING.items():
        monkeypatch.setenv(f"SUCTIONBOARD_{key.upper()}", str(value))
    get_settings.cache_clear()
    try:
        assert main(["db", "upgrade"]) == 0
        assert main(["admin", "create-user", "root", "--admin"]) == 0
        token = capsys.readouterr().out.strip().splitlines()[-1]
        monkeypatch.setattr("sys.stdin", io.StringIO("short\n"))
        assert main(["admin", "set-password", "root"]) == 1
        assert "password must be" in capsys.readouterr().err
        monkeypatch.setattr("sys.stdin", io.StringIO("the root password\n"))
        assert main(["admin", "set-password", "nobody"]) == 1
        monkeypatch.setattr("sys.stdin", io.StringIO("the root password\n"))
        assert main(["admin", "set-password", "root"]) == 0
        client = TestClient(create_app(get_settings(), include_web=False))
        csrf = client.get("/api/v1/auth/csrf").json()["csrf_token"]
        r = client.post("/api/v1/auth/login", json={"name": "root", "password": "the root password"},
                        headers={"X-CSRF-Token": csrf})
        assert r.status_code == 200 and r.json()["user"]["is_admin"] is True
        assert client.get("/api/v1/admin/users").status_code == 200  # the console's API, by cookie
        assert client.get("/api/v1/me", headers={"Authorization": f"Bearer {token}"}).json()["name"] == "root"
    finally:
        get_settings.cache_clear()
        db.dispose_engines()
