"""The client takes the server's facts instead of constants of its own: the row limit per view
(``max_rows`` of ``GET /benchmarks``) and the archive type (detected by content, as the server does)."""

from __future__ import annotations

import tarfile
from pathlib import Path

import httpx
import numpy as np
import pytest

from server.models import Submission
from tests.evaluator.helpers import valid_rows
from tests.server.helpers import BENCH, member_names
from tests.server.live import LiveServer, live_server

LIMIT = 6  # the server's max_rows_per_view in these tests (the protocol's default is 4096)


@pytest.fixture
def live(_sqlite_template: Path, tmp_path: Path):  # type: ignore[no-untyped-def]
    with live_server(_sqlite_template, tmp_path, max_rows_per_view=LIMIT) as server:
        yield server


def _dump(root: Path, rows: int) -> Path:
    for i, name in enumerate(member_names()):
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, arr_0=valid_rows(rows, seed=i))
    return root


def _submit(live: LiveServer, dump: Path, method: str) -> int:
    from suctionboard.cli import main

    return main(["submit", "--server", live.url, "--token", live.tokens["alice"], "--benchmark", BENCH,
                 "--camera", "realsense", "--dump", str(dump), "--method", method, "--quiet"])


def _stored(live: LiveServer) -> list[Submission]:
    from server.db import session_scope

    with session_scope(live.settings) as s:
        items = s.query(Submission).order_by(Submission.id).all()
        s.expunge_all()
        return items


def test_benchmarks_expose_the_server_row_limit(live: LiveServer) -> None:
    listed = httpx.get(f"{live.url}/api/v1/benchmarks").json()
    assert [b["max_rows"] for b in listed] == [LIMIT]
    assert httpx.get(f"{live.url}/api/v1/benchmarks/{BENCH}").json()["max_rows"] == LIMIT


def test_submit_validates_against_the_server_limit(live: LiveServer, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    # 8 rows per view: fine for the protocol's default (4096), too many for this server
    assert _submit(live, _dump(tmp_path / "big", LIMIT + 2), "Too many rows") == 1
    err = capsys.readouterr().err
    assert f"more than {LIMIT} rows" in err and "nothing was uploaded" in err
    assert _stored(live) == []
    # a folder within the limit is packed with that limit and uploaded
    assert _submit(live, _dump(tmp_path / "ok", LIMIT - 2), "Within the limit") == 0
    (sub,) = _stored(live)
    assert sub.method_name == "Within the limit" and sub.archive_path.endswith(".zip")


def test_submit_sends_a_tar_as_a_tar(live: LiveServer, tmp_path: Path) -> None:
    dump = _dump(tmp_path / "dump", 4)
    archive = tmp_path / "submission.bin"  # the name says nothing: the type comes from the content
    with tarfile.open(archive, "w") as tf:
        for name in member_names():
            tf.add(dump / name, arcname=name)
    assert _submit(live, archive, "Tar") == 0
    (sub,) = _stored(live)
    assert sub.archive_path.endswith(".tar")
    not_archive = tmp_path / "notes.txt"
    not_archive.write_text("not an archive\n" * 50)
    assert _submit(live, not_archive, "Text") == 1  # refused by the client, before any upload
    assert len(_stored(live)) == 1
