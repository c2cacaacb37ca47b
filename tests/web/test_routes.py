"""The page routes render local-only HTML (no CDN, every referenced asset served) and escape path input."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from tests.web.fake_api import FakeApi, build_app


@pytest.fixture(scope="module")
def client():  # type: ignore[no-untyped-def]
    with TestClient(build_app(FakeApi())) as c:
        yield c


@pytest.mark.parametrize("path", ["/", "/leaderboard/tiny", "/submit", "/my-submissions", "/submissions/3", "/view3d"])
def test_pages_reference_only_local_assets(client: TestClient, path: str) -> None:
    r = client.get(path)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    refs = re.findall(r'(?:src|href)="([^"]+)"', r.text)
    assert refs and all(not re.match(r"(https?:)?//", ref) for ref in refs), refs
    for ref in refs:
        if ref.startswith("/static/"):
            assert client.get(ref).status_code == 200, ref


def test_path_input_is_escaped(client: TestClient) -> None:
    r = client.get("/leaderboard/a%22b%3Cx%3E")
    assert 'a"b<x>' not in r.text and "a&#34;b&lt;x&gt;" in r.text

