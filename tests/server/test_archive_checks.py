"""Archive checks on member lists (pure, no database)."""

from __future__ import annotations

import gzip
import io
import tarfile
from pathlib import Path

import pytest

from server.archive_checks import ArchiveLimits, ArchiveRejected, check_archive, detect_kind, unsafe_name_problem
from tests.server.helpers import member_names, npz_bytes, tar_archive, zip_archive

LIMITS = ArchiveLimits(max_members=1000, max_uncompressed_bytes=1 << 30, max_compression_ratio=200)


def _write(tmp_path: Path, data: bytes, name: str = "a") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


@pytest.mark.parametrize("name,why", [
    ("a/b.npz", None), ("test_seen/scene_0100/x.npz", None), ("a..b/c.npz", None),
    ("/etc/passwd", "absolute path"), ("C:/x.npz", "absolute path"), ("\\\\server\\x", "absolute path"),
    ("../x", "'..' component"), ("a/../../x", "'..' component"), ("a\\..\\x", "'..' component"),
])
def test_unsafe_names(name: str, why: str | None) -> None:
    assert unsafe_name_problem(name) == why


def test_valid_archives_report_counts(tmp_path: Path) -> None:
    n = len(member_names())
    for data, kind in ((zip_archive(), "zip"), (tar_archive(), "tar"), (tar_archive(gz=True), "tar.gz")):
        path = _write(tmp_path, data, kind)
        assert detect_kind(path) == kind
        info = check_archive(path, LIMITS)
        assert (info.kind, info.members) == (kind, n) and info.uncompressed_bytes >= n * len(npz_bytes())


def test_message_lists_examples_and_counts(tmp_path: Path) -> None:
    members = {f"../e{i}.npz": b"x" for i in range(7)} | {"/abs.npz": b"x", "ok.npz": b"x"}
    with pytest.raises(ArchiveRejected) as exc:
        check_archive(_write(tmp_path, tar_archive(members)), LIMITS)
    msg = exc.value.message
    assert exc.value.status_code == 422 and "8 unsafe member(s)" in msg
    assert "7 member(s) with '..' component ('../e0.npz', '../e1.npz'" in msg and " ..." in msg
    assert "1 absolute path(s) ('/abs.npz')" in msg


def test_gzip_bomb_stops_early(tmp_path: Path) -> None:
    """A tar.gz declaring a huge member is refused at its header, before its data is inflated."""
    buf = io.BytesIO()
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w") as tf:
        ti = tarfile.TarInfo("big.npz")
        ti.size = 40 * 1024 * 1024
        tf.addfile(ti, io.BytesIO(bytes(ti.size)))
    with gzip.GzipFile(fileobj=buf, mode="wb", compresslevel=9) as gz:
        gz.write(raw.getvalue())
    path = _write(tmp_path, buf.getvalue())
    assert path.stat().st_size < 1024 * 1024
    with pytest.raises(ArchiveRejected) as exc:
        check_archive(path, LIMITS)
    assert exc.value.status_code == 413 and "compression bomb" in exc.value.message


def test_truncated_tar_is_corrupt(tmp_path: Path) -> None:
    data = tar_archive(gz=True)
    with pytest.raises(ArchiveRejected) as exc:
        check_archive(_write(tmp_path, data[: len(data) // 2]), LIMITS)
    assert exc.value.status_code == 400 and "corrupt" in exc.value.message
