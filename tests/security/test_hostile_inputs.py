"""Hostile inputs against a real server process and a real Celery worker process (redis, SQLite).

Every case ends in a 4xx, or in a ``failed`` submission whose reason names the member; the
``case`` fixture bounds the peak RSS growth of both processes (server ≤ 64 MiB, worker ≤ 256 MiB,
default limits), refuses any 5xx and checks that nothing is left in storage or ``.incoming``.
"""

from __future__ import annotations

import socket
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select

from evaluator.protocol import OUTCOMES
from tests.security import hostile as H
from tests.security.stack import Stack

VIEWS = [f"test_seen/scene_0100/realsense/suction/{v:04d}.npz" for v in range(6)]


@pytest.fixture(scope="module")
def good_members(tiny_submission: Path) -> dict[str, bytes]:
    return {m: (tiny_submission / m).read_bytes() for m in VIEWS}


def with_view0(good: dict[str, bytes], data: bytes) -> bytes:
    return H.zip_of({**good, H.VIEW0: data})


def _unit_rows(n: int, cols: int = 7, dtype: str = "<f4") -> np.ndarray:
    a = np.zeros((n, cols), dtype=dtype)
    a[:, 0] = np.linspace(0.9, 0.1, n)
    a[:, 3] = 1.0
    a[:, min(6, cols - 1)] = 0.5
    return a


# (case id, view-0 file builder, fragment expected in the failure reason besides the member name)
ARRAY_CASES: list[tuple[str, Callable[[], bytes], str]] = [
    ("bomb-20Mx7-deflated", lambda: H.honest_bomb(20_000_000, 7, "<f4"), "20000000 rows"),
    ("header-declares-20Mx7", lambda: H.lying_npz((20_000_000, 7)), "20000000 rows"),
    ("rows-over-max", lambda: H.npz_array(_unit_rows(4097)), "4097 rows"),
    ("six-columns", lambda: H.npz_array(_unit_rows(10, 6)), "fewer than 7 columns"),
    ("sixty-five-columns", lambda: H.npz_array(_unit_rows(10, 65)), "more than 64 columns"),
    ("one-d", lambda: H.npz_array(np.zeros(70, dtype="<f4")), "not 2-D"),
    ("three-d", lambda: H.npz_array(np.zeros((4, 7, 2), dtype="<f4")), "not 2-D"),
    ("object-pickle", lambda: H.npz_array(np.array([[object()] * 7] * 2, dtype=object)), "not readable"),
    ("complex", lambda: H.npz_array(np.zeros((4, 7), dtype=np.complex128)), "dtype is not float16"),
    ("bool", lambda: H.npz_array(np.ones((4, 7), dtype=bool)), "dtype is not float16"),
    ("datetime", lambda: H.npz_array(np.zeros((4, 7), dtype="datetime64[s]")), "dtype is not float16"),
    ("timedelta", lambda: H.npz_array(np.zeros((4, 7), dtype="timedelta64[s]")), "dtype is not float16"),
    ("int64", lambda: H.npz_array(np.ones((4, 7), dtype=np.int64)), "dtype is not float16"),
    ("unicode", lambda: H.npz_array(np.full((4, 7), "abc")), "dtype is not float16"),
    ("structured", lambda: H.npz_array(np.zeros((4, 7), dtype=[("a", "<f4"), ("b", "<f8")])), "dtype is not float16"),
    ("header-too-long", lambda: H.npz_of(H.npy_header((4, 7), pad=100_000) + bytes(112)), "header of"),
    ("header-not-a-dict", lambda: H.npz_of(b"\x93NUMPY\x01\x00\x10\x00[1, 2, 3]     \n" + bytes(64)), "invalid or oversized"),
    ("header-negative-shape", lambda: H.npz_of(H.npy_header((-1, 7)) + bytes(64)), "invalid or oversized"),
    ("ratio-bomb-4096x64", lambda: H.npz_array(np.zeros((4096, 64)), compress=True), "ratio"),
    ("npz-with-1000-entries", lambda: H.npz_many_entries(1000), "entries"),
    ("nan-rows", lambda: H.npz_array(np.where(np.arange(70).reshape(10, 7) == 8, np.nan, _unit_rows(10))), "NaN"),
    ("truncated-data", lambda: H.npz_of(H.npy_header((100, 7)) + bytes(10 * 28)), "not readable"),
    ("garbage", lambda: b"\x00garbage" * 100, "not readable"),
    ("wrong-key", lambda: H.npz_of(H.npy_header((4, 7)) + bytes(112), name="foo.npy"), "arr_0"),
    ("file-larger-than-any-view", lambda: np.random.default_rng(0).bytes(4 << 20), "larger than any valid view"),
]


@pytest.mark.parametrize("builder,fragment", [(b, f) for _, b, f in ARRAY_CASES], ids=[c[0] for c in ARRAY_CASES])
def test_array_bombs_fail_naming_the_member(case: Stack, good_members: dict[str, bytes],
                                            builder: Callable[[], bytes], fragment: str) -> None:
    r = case.upload(with_view0(good_members, builder()), who="alice")
    assert r.status_code == 202, r.text
    status, reason = case.wait_status(r.json()["id"], {"failed", "finished"})
    assert status == "failed" and H.VIEW0 in reason and fragment in reason, reason


# ----------------------------------------------------------------------------------------- archives
def _refused(case: Stack, data: bytes, status: int, fragment: str, who: str = "bob") -> None:
    before = case.submission_count()
    r = case.upload(data, who=who)
    assert r.status_code == status and fragment in r.json()["detail"], (r.status_code, r.text[:500])
    assert case.submission_count() == before


def test_tar_gnu_long_name_64mib(case: Stack, tmp_path: Path) -> None:
    path = H.tar_gz_header_bomb(64 << 20, b"L", tmp_path / "longname.tar.gz")
    _refused(case, path.read_bytes(), 413, "GNU long name record of 67108864 bytes")


def test_tar_pax_record_128mib(case: Stack, tmp_path: Path) -> None:
    path = H.tar_gz_header_bomb(128 << 20, b"x", tmp_path / "pax.tar.gz")
    _refused(case, path.read_bytes(), 413, "pax header record of 134217728 bytes")


def test_tar_member_name_too_long(case: Stack) -> None:
    _refused(case, H.tar_of([("a/" * 150 + "x.npz", b"x")]), 422, "longer than 256 characters")


def test_tar_member_name_with_control_characters(case: Stack) -> None:
    _refused(case, H.tar_of([("test_seen/\x1b[31mred.npz", b"x")]), 422, "control characters")


def test_zip_member_name_with_newline(case: Stack) -> None:
    _refused(case, H.zip_of({"test_seen/evil\nname.npz": b"x"}), 422, "control characters")


@pytest.mark.parametrize("zip64,status,fragment", [
    (True, 413, "2200000 entries"),  # over the member limit: refused from the record, nothing listed
    (False, 400, "corrupt zip"),  # 65000 claimed (under the limit) but no directory behind them
], ids=["zip64-eocd-2.2M", "eocd-65k-lying"])
def test_zip_directory_counts_come_from_the_eocd(case: Stack, zip64: bool, status: int, fragment: str) -> None:
    entries = 2_200_000 if zip64 else 65_000
    _refused(case, H.zip_claiming_entries(entries, zip64=zip64), status, fragment)


@pytest.fixture(scope="module")
def outnumbered_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """End record: 18 entries; central directory: 1,000,000 headers (58 MB)."""
    return H.zip_directory_outnumbering_its_end_record(18, 1_000_000, tmp_path_factory.mktemp("zip") / "lying.zip")


def test_zip_directory_holding_more_than_its_end_record_claims_is_refused(case: Stack, outnumbered_zip: Path) -> None:
    _refused(case, outnumbered_zip.read_bytes(), 400, "more entries than the 18 its end record claims")


def test_worker_refuses_a_directory_outnumbering_its_end_record(case: Stack, outnumbered_zip: Path) -> None:
    """The worker lists the stored archive itself (as if the server had let it through): bounded,
    and the submission fails naming the problem, instead of ``zipfile`` listing a million entries."""
    import shutil

    from server.models import Benchmark
    from server.queue import enqueue_submission
    from tests.worker.helpers import create_submission

    archive = case.settings.archives_dir / "outnumbered.zip"
    shutil.copyfile(outnumbered_zip, archive)
    with case.session() as s:
        bench_id = s.scalar(select(Benchmark.id).where(Benchmark.name == "tiny"))
    sid = create_submission(case.settings, bench_id, archive, user="dave", splits=["test_seen"])
    enqueue_submission(sid, 1, case.settings)
    status, reason = case.wait_status(sid, {"failed", "finished"})
    assert status == "failed" and "more entries than the 18 its end record claims" in (reason or ""), reason


def test_zip_duplicate_members(case: Stack, good_members: dict[str, bytes]) -> None:
    pairs = [*good_members.items(), (H.VIEW0, good_members[H.VIEW0])]
    _refused(case, H.zip_pairs(pairs), 422, "duplicate member")


def test_tar_duplicate_members(case: Stack, good_members: dict[str, bytes]) -> None:
    pairs = [*good_members.items(), ("./" + H.VIEW0, good_members[H.VIEW0])]
    _refused(case, H.tar_of(pairs), 422, "duplicate member")


def test_zip_compression_bomb_300mib(case: Stack) -> None:
    _refused(case, H.zip_bomb_member(300 << 20), 413, "compression bomb")


@pytest.mark.parametrize("kind", ["symlink", "hardlink", "device"])
def test_tar_links_and_devices(case: Stack, kind: str) -> None:
    _refused(case, H.tar_special(kind), 422, "unsafe archive")


@pytest.mark.parametrize("name,fragment", [("/etc/passwd", "absolute path"), ("../../x.npz", "'..' component")],
                         ids=["absolute", "dotdot"])
def test_unsafe_member_paths(case: Stack, name: str, fragment: str) -> None:
    _refused(case, H.zip_of({name: b"x"}), 422, fragment)


def test_not_an_archive(case: Stack) -> None:
    _refused(case, b"GIF89a" + bytes(1000), 400, "unsupported archive type")


def test_twenty_thousand_entries_within_limits_stay_bounded(case: Stack) -> None:
    members = {f"junk{i:05d}.txt": b"" for i in range(20_000)}
    r = case.upload(H.zip_of(members), who="carol")
    assert r.status_code == 202, r.text
    status, reason = case.wait_status(r.json()["id"], {"failed", "finished"})
    assert status == "failed" and "junk00000.txt" in reason, reason


# --------------------------------------------------------------------------------- slow / oversized
def _raw(case: Stack, head: bytes, timeout: float = 10.0) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", case.server.port), timeout=timeout)
    s.sendall(head)
    return s


def _read_all(s: socket.socket, limit_s: float) -> tuple[bytes, float]:
    """Everything the server sends until it closes (or ``limit_s``); returns (bytes, seconds)."""
    start, out = time.monotonic(), b""
    s.settimeout(limit_s)
    try:
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            out += chunk
    except TimeoutError:
        raise AssertionError(f"connection still open after {limit_s} s (got {out[:200]!r})") from None
    except ConnectionResetError:
        pass
    return out, time.monotonic() - start


def _post_head(case: Stack, length: int, extra: str = "") -> bytes:
    return (f"POST /api/v1/submissions?benchmark=tiny&camera=realsense&method_name=x HTTP/1.1\r\n"
            f"Host: 127.0.0.1\r\nAuthorization: Bearer {case.tokens['dave']}\r\n"
            f"Content-Type: application/zip\r\nContent-Length: {length}\r\n{extra}\r\n").encode()


def test_declared_oversize_upload_is_413_and_the_connection_closed(case: Stack) -> None:
    s = _raw(case, _post_head(case, 3 << 30))
    s.sendall(b"PK" * 1000)
    out, _ = _read_all(s, 10)
    assert out.startswith(b"HTTP/1.1 413") and b"connection: close" in out.lower()
    case.statuses.append(413)


def test_half_open_sockets_are_closed_after_the_header_timeout(case: Stack) -> None:
    socks = [_raw(case, b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\n") for _ in range(300)]
    deadline = case.settings.http_header_timeout + 8
    try:
        for s in socks:
            out, _ = _read_all(s, deadline)
            assert out == b""
    finally:
        for s in socks:
            s.close()
    assert case.request("GET", "/api/v1/health").status_code == 200


def test_stalled_upload_body_is_408_and_closed(case: Stack) -> None:
    s = _raw(case, _post_head(case, 100_000))
    s.sendall(b"PK\x03\x04")
    out, took = _read_all(s, case.settings.upload_idle_timeout + 10)
    assert out.startswith(b"HTTP/1.1 408") and b"connection: close" in out.lower(), out[:300]
    case.statuses.append(408)


def test_trickling_upload_below_the_minimum_rate_is_cut_off(case: Stack) -> None:
    s = _raw(case, _post_head(case, 10_000_000))
    start, out = time.monotonic(), b""
    s.settimeout(0.5)
    while time.monotonic() - start < 20:
        try:
            s.sendall(b"x" * 512)  # 1 KiB/s
        except (BrokenPipeError, ConnectionResetError):
            break
        try:
            out += s.recv(65536)
            if out:
                out += _read_all(s, 10)[0]  # the rest of the response, then the server closes
                break
        except TimeoutError:
            pass
    s.close()
    assert out.startswith(b"HTTP/1.1 408") and b"slower than the minimum" in out, out[:300]
    case.statuses.append(408)


def test_oversized_request_head_is_431(case: Stack) -> None:
    s = _raw(case, b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\nX-Junk: " + b"a" * (200 * 1024))
    out, _ = _read_all(s, 10)
    assert out.startswith(b"HTTP/1.1 431")
    case.statuses.append(431)


# ----------------------------------------------------------------------------------------- small ones
def test_bad_token_on_the_leaderboard_is_401(case: Stack) -> None:
    r = case.request("GET", "/api/v1/leaderboards/tiny", headers={"Authorization": "Bearer sb_forged"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert case.request("GET", "/api/v1/leaderboards/tiny").status_code == 200


def test_locked_database_gives_503_with_retry_after_quickly(case: Stack) -> None:
    db_file = case.settings.database_url.removeprefix("sqlite:///")
    data = H.zip_of({H.VIEW0: b"x"})
    holder = sqlite3.connect(db_file, timeout=1, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        start = time.monotonic()
        r = case.upload(data, who="dave")  # the quota's lock needs the write lock
        took = time.monotonic() - start
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    case.expected_5xx.append(503)  # the one 5xx this suite asks for
    assert r.status_code == 503 and int(r.headers["retry-after"]) >= 1, r.text
    assert took < case.settings.db_busy_timeout + 5


def test_stale_partial_uploads_are_swept_at_start(case: Stack) -> None:
    assert not (case.settings.incoming_dir / "stale-upload.part").exists()
    assert "removed 1 stale partial upload" in case.server.log.read_text()


# ------------------------------------------------------------------------ reuse, CSV, the 3-D view
ARCHIVES: dict[str, bytes] = {}  # the exact bytes of the finished evaluations (zip entries carry timestamps)


@pytest.fixture(scope="module")
def finished(stack: Stack, good_members: dict[str, bytes]) -> dict[str, int]:
    """Three finished evaluations: alice private, carol public (CSV formula method name), dave
    public then hidden by the admin; their archives' bytes are kept in :data:`ARCHIVES`."""
    ids = {}
    for who, public, method, extra in (("alice", False, "private one", b""), ("carol", True, "=HYPERLINK(\"x\")", b"c"),
                                       ("dave", True, "hidden one", b"d")):
        data = H.zip_of({**good_members, "test_seen/.note": b"note " + extra}) if extra else H.zip_of(good_members)
        ARCHIVES[who] = data
        r = stack.upload(data, who=who, method_name=method, is_public=str(public).lower())
        assert r.status_code == 202, r.text
        ids[who] = r.json()["id"]
    for who, sid in ids.items():
        status, reason = stack.wait_status(sid, {"failed", "finished"}, timeout=300)
        assert status == "finished", (who, reason)
    r = stack.request("PATCH", f"/api/v1/submissions/{ids['dave']}", "admin", json={"hidden": True})
    assert r.status_code == 200
    return ids


def test_private_evaluation_is_not_reused_nor_revealed(case: Stack, finished: dict[str, int], good_members) -> None:  # type: ignore[no-untyped-def]
    r = case.upload(ARCHIVES["alice"], who="bob", method_name="copycat")
    assert r.status_code == 202 and r.json()["reused_from"] is None and "reused" not in r.json()["message"], r.text
    sid = r.json()["id"]
    anon = case.request("GET", f"/api/v1/submissions/{sid}").json()
    assert anon["reused_from"] is None and not any("reused" in (e["reason"] or "") for e in anon["events"])
    case.request("POST", f"/api/v1/submissions/{sid}/cancel", "bob")
    case.wait_status(sid, {"cancelled", "failed", "finished"})


def test_hidden_evaluation_does_not_come_back_under_a_new_owner(case: Stack, finished: dict[str, int], good_members) -> None:  # type: ignore[no-untyped-def]
    r = case.upload(ARCHIVES["dave"], who="bob", method_name="resurrected")
    assert r.status_code == 202 and r.json()["reused_from"] is None, r.text
    sid = r.json()["id"]
    cancel = case.request("POST", f"/api/v1/submissions/{sid}/cancel", "bob")
    board = case.request("GET", "/api/v1/leaderboards/tiny").json()
    assert "hidden one" not in str(board)
    if cancel.status_code == 409:
        # on a loaded machine the worker may score bob's few views before the cancel arrives: then
        # bob's row is his own fresh evaluation (never dave's hidden one reused), which may be listed
        assert "already finished" in cancel.text, cancel.text
        sub = case.request("GET", f"/api/v1/submissions/{sid}", "bob").json()
        assert sub["reused_from"] is None and not any("reused" in (e["reason"] or "") for e in sub["events"]), sub
    else:
        assert cancel.status_code == 200, cancel.text
        assert "resurrected" not in str(board)


def test_public_evaluation_is_reused(case: Stack, finished: dict[str, int], good_members) -> None:  # type: ignore[no-untyped-def]
    r = case.upload(ARCHIVES["carol"], who="bob", method_name="same bytes as carol", is_public="false")
    assert r.status_code == 202 and r.json()["reused_from"] == finished["carol"], r.text


def test_csv_formula_cells_are_neutralised(case: Stack, finished: dict[str, int]) -> None:
    r = case.request("GET", "/api/v1/leaderboards/tiny", params={"format": "csv"})
    assert r.status_code == 200
    cells = [c for line in r.text.splitlines() for c in line.split(",")]
    assert any(c.startswith("\"'=HYPERLINK") or c.startswith("'=HYPERLINK") for c in cells), r.text[:500]
    assert not any(c.lstrip('"').startswith(("=", "+", "@")) for c in cells)


def test_view3d_of_a_failed_bomb_submission_is_refused(case: Stack, good_members: dict[str, bytes]) -> None:
    bomb = H.honest_bomb(20_000_000, 7, "<f4")
    r = case.upload(H.zip_of({**good_members, "train/scene_0000/realsense/suction/0000.npz": bomb}), who="carol",
                    method_name="viewbomb")
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    status, reason = case.wait_status(sid, {"failed", "finished"})
    assert status == "failed" and "train/scene_0000" in reason
    r = case.request("GET", "/web/api/view3d/tiny/0/realsense/0", params={"submission": sid})
    assert r.status_code == 409 and "only finished" in r.json()["detail"]


@pytest.mark.parametrize("path,params", [
    ("/web/api/view3d/tiny/0/realsense/0", {"submission": 2**40}),
    ("/web/api/view3d/tiny/0/realsense/0", {"submission": -3}),
    ("/web/api/view3d/tiny/0/realsense/0", {"submission": "1e9"}),
    ("/web/api/view3d/tiny/99999999/realsense/0", {}),
    ("/web/api/view3d/tiny/0/realsense/-1", {}),
    ("/web/api/view3d/tiny/0/nocam/0", {}),
    ("/web/api/view3d/nobench/0/realsense/0", {}),
    ("/web/api/view3d/tiny/0/realsense/0", {"submission": 999_999}),
], ids=["id-2^40", "id-negative", "id-float", "scene-huge", "view-negative", "camera", "benchmark", "id-unknown"])
def test_view3d_bad_ids_are_4xx(case: Stack, path: str, params: dict) -> None:  # type: ignore[type-arg]
    r = case.request("GET", path, params=params)
    assert 400 <= r.status_code < 500 and r.headers["content-type"].startswith("application/json"), r.text


def test_view3d_outcomes_come_from_the_worker(case: Stack, finished: dict[str, int]) -> None:
    sid = finished["carol"]
    path, params = "/web/api/view3d/tiny/100/realsense/0", {"submission": sid, "max_points": 2000}
    first = case.request("GET", path, "admin", params=params)
    assert first.status_code == 200 and first.json()["pending"] is True and first.json()["outcomes"] is False

    def ready():  # type: ignore[no-untyped-def]
        d = case.request("GET", path, "admin", params=params).json()
        return d if d["outcomes"] else None

    from tests.fixtures.services import wait_for

    d = wait_for(ready, 90, 0.5, "the worker's outcomes")
    assert d["suctions"] and {s["outcome"] for s in d["suctions"]} <= set(OUTCOMES)


def test_view3d_anonymous_requests_are_rate_limited(case: Stack) -> None:
    codes = [case.request("GET", "/web/api/view3d/tiny/0/realsense/0", params={"max_points": 100}).status_code
             for _ in range(case.settings.view3d_anonymous_per_minute + 1)]
    assert codes[-1] == 429 and all(c in (200, 429) for c in codes)
