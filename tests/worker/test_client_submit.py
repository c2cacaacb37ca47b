"""The submission client against a live server, real Redis and a real worker:
``suctionboard submit --wait --json`` of the Normal-STD baseline prints the same AP as
``evaluator.evaluate.evaluate``; ``status`` and ``leaderboard`` show it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from suctionboard.cli import main
from tests.web.conftest import ServerThread
from tests.worker import helpers

pytestmark = pytest.mark.e2e


def test_submit_wait_json_prints_the_evaluated_ap(sqlite_url: str, redis_url: str, service_factory,  # type: ignore[no-untyped-def]
                                                  worker_factory, tiny_submission: Path, reference, capsys) -> None:
    from server.main import create_app

    svc = service_factory(sqlite_url, redis_url)
    worker_factory(svc.env, concurrency=1)
    token = helpers.api_token(svc.settings)
    with ServerThread(create_app(svc.settings, include_web=False)) as server:
        common = ["--server", server.url, "--token", token]
        rc = main(["submit", *common, "--benchmark", "tiny", "--camera", "realsense", "--dump", str(tiny_submission),
                   "--method", "Normal-STD (client)", "--wait", "--json", "--timeout", "180"])
        out = capsys.readouterr().out
        assert rc == 0, out
        sub = json.loads(out)
        assert sub["status"] == "finished"
        got = sub["results"]["splits"]["all"]["metrics"]
        decimals = svc.settings.hidden_metric_decimals  # what the owner sees of hidden scenes: rounded values
        for name, value in reference["summary"]["splits"]["all"]["metrics"].items():
            assert got[name] == round(value, decimals), name

        import httpx

        listed = httpx.get(f"{server.url}/api/v1/submissions", headers={"Authorization": f"Bearer {token}"}).json()
        item = next(i for i in listed["items"] if i["id"] == sub["id"])
        assert item["summary"]["splits"]["all"]["metrics"]["AP"] == round(
            reference["summary"]["splits"]["all"]["metrics"]["AP"], decimals)

        assert main(["status", *common, str(sub["id"])]) == 0
        text = capsys.readouterr().out
        assert f"submission {sub['id']}" in text and "finished" in text
        assert f"{100 * reference['summary']['splits']['all']['metrics']['AP']:.2f}" in text

        assert main(["leaderboard", *common, "--benchmark", "tiny", "--camera", "realsense"]) == 0
        board = capsys.readouterr().out
        assert "Normal-STD (client)" in board
        assert f"{100 * reference['summary']['splits']['all']['metrics']['AP']:.2f}" in board


def test_submit_refuses_an_invalid_dump_before_uploading(sqlite_url: str, redis_url: str, service_factory,  # type: ignore[no-untyped-def]
                                                          tmp_path: Path, capsys) -> None:
    import numpy as np

    from server.main import create_app

    svc = service_factory(sqlite_url, redis_url)
    token = helpers.api_token(svc.settings)
    bad = tmp_path / "bad" / "test_seen" / "scene_0100" / "realsense" / "suction"
    bad.mkdir(parents=True)
    np.savez(bad / "0000.npz", np.zeros((4, 3)))
    with ServerThread(create_app(svc.settings, include_web=False)) as server:
        rc = main(["submit", "--server", server.url, "--token", token, "--benchmark", "tiny", "--camera", "realsense",
                   "--dump", str(tmp_path / "bad"), "--method", "broken", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "missing_views" in err and "too_few_columns" in err and "nothing was uploaded" in err
    from sqlalchemy import func, select

    from server.db import session_scope
    from server.models import Submission

    with session_scope(svc.settings) as s:
        assert s.scalar(select(func.count(Submission.id))) == 0
