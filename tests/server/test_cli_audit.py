"""Issue 24, row 9: admin changes made outside HTTP are audited (actor ``cli``), and each start-up
(``admin bootstrap``, what ``bin/run-service`` / ``suctionboard up`` run) replaces its own named
admin token instead of adding one more live 365-day token."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from sqlalchemy import select

from server.settings import get_settings
from suctionboard.cli import main
from tests.server.accounts_helpers import FAST_HASHING
from tests.server.test_cli import _dataset, cli_env  # noqa: F401 -- pytest fixtures imported for their names (and helpers re-exported)


def _audit() -> list[tuple[str, str, str]]:
    from server.db import session_scope
    from server.models import AuditEntry

    with session_scope(get_settings()) as s:
        return [(a.actor_name, a.action, a.target) for a in s.scalars(select(AuditEntry).order_by(AuditEntry.id))]


def test_cli_admin_changes_are_audited(cli_env: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    for key, value in FAST_HASHING.items():
        monkeypatch.setenv(f"SUCTIONBOARD_{key.upper()}", str(value))
    get_settings.cache_clear()
    assert main(["db", "upgrade"]) == 0
    assert main(["admin", "create-user", "boss", "--admin"]) == 0
    assert main(["admin", "token", "boss"]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("the boss's passphrase\n"))
    assert main(["admin", "set-password", "boss"]) == 0
    ds = _dataset(tmp_path, with_hash=True)
    assert main(["admin", "add-benchmark", "--name", "tiny", "--root", str(ds)]) == 0
    assert main(["admin", "add-benchmark", "--name", "tiny", "--root", str(ds), "--update"]) == 0
    capsys.readouterr()
    assert _audit() == [("cli", "user.create", "user:1"), ("cli", "token.create", "user:1"),
                        ("cli", "token.create", "user:1"), ("cli", "user.set_password", "user:1"),
                        ("cli", "benchmark.register", "benchmark:tiny"), ("cli", "benchmark.update", "benchmark:tiny")]
    # refused commands change nothing and record nothing
    assert main(["admin", "token", "ghost"]) == 1
    assert main(["admin", "create-user", "boss"]) == 1
    assert len(_audit()) == 6


def test_each_start_up_replaces_its_own_token(cli_env: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from fastapi.testclient import TestClient

    from server.bootstrap import STARTUP_TOKEN_NAME
    from server.db import session_scope
    from server.main import create_app
    from server.models import ApiToken

    tokens = []
    for _ in range(3):
        assert main(["admin", "bootstrap"]) == 0
        tokens.append(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["admin", "token", "admin"]) == 0  # an operator's own token is not a start-up token
    own = capsys.readouterr().out.strip().splitlines()[-1]
    with session_scope(get_settings()) as s:
        live = s.scalars(select(ApiToken).where(ApiToken.revoked.is_(False))).all()
        assert sorted(t.name for t in live) == ["", STARTUP_TOKEN_NAME]
    client = TestClient(create_app(get_settings(), include_web=False))
    status = [client.get("/api/v1/me", headers={"Authorization": f"Bearer {t}"}).status_code for t in tokens + [own]]
    assert status == [401, 401, 200, 200]
    assert main(["admin", "bootstrap"]) == 0  # and the operator's token survives the next start-up
    assert client.get("/api/v1/me", headers={"Authorization": f"Bearer {own}"}).status_code == 200
    actions = [a for _, a, _ in _audit()]
    assert actions == ["user.create", "token.replace", "token.replace", "token.replace", "token.create", "token.replace"]
