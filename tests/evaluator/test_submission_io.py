"""Reading submissions from folders and archives (PROTOCOL.md §1): members, arrays, names, errors."""

from __future__ import annotations

import io
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluator.submission import (FolderSubmission, SubmissionError, SubmissionReader, TarSubmission,
                                  ZipSubmission, load_npz_array, open_submission, parse_member, view_member)
from tests.evaluator import helpers as H



@pytest.fixture()
def dump(tmp_path: Path) -> tuple[Path, dict[str, np.ndarray]]:
    arrays = {
        view_member(100, "realsense", 0): H.valid_rows(5, seed=1),
        view_member(100, "realsense", 1): H.valid_rows(3, seed=2).astype(np.float32),
        view_member(131, "realsense", 0): np.zeros((0, 7)),
        view_member(165, "kinect", 12): np.hstack([H.valid_rows(4, seed=3), np.ones((4, 2))]),
    }
    root = tmp_path / "dump"
    for m, a in arrays.items():
        H.save_member(root, m, a)
    return root, arrays


def _archive(kind: str, src: Path, dst_dir: Path, top: str | None = None) -> Path:
    if kind == "folder":
        return src
    if kind == "zip":
        return H.make_zip(src, dst_dir / "s.zip", top=top)
    if kind == "zip-stored":
        return H.make_zip(src, dst_dir / "s.zip", top=top, compression=zipfile.ZIP_STORED)
    return H.make_tar(src, dst_dir / f"s.{kind}", top=top, gz=kind in ("tar.gz", "tgz"))


KINDS = ["folder", "zip", "zip-stored", "tar",
         "tar.gz", "tgz"]
READER = {"folder": FolderSubmission, "zip": ZipSubmission, "zip-stored": ZipSubmission, "tar": TarSubmission,
          "tar.gz": TarSubmission, "tgz": TarSubmission}


@pytest.mark.parametrize("kind", KINDS)
def test_readers_give_the_same_members_and_arrays(dump, tmp_path, kind):
    root, arrays = dump
    path = _archive(kind, root, tmp_path)
    with open_submission(path) as r:
        assert isinstance(r, READER[kind])
        assert r.members() == sorted(arrays)
        for m, a in arrays.items():
            got = r.load(m)
            assert got.dtype == a.dtype and got.shape == a.shape
            np.testing.assert_array_equal(got, a)


@pytest.mark.parametrize("kind", ["zip", "tar.gz", "tar"])
def test_single_top_folder_is_stripped(dump, tmp_path, kind):
    root, arrays = dump
    with open_submission(_archive(kind, root, tmp_path, top="my-method-v2")) as r:
        assert r.members() == sorted(arrays)
        assert r.prefix == "my-method-v2/"
        m = sorted(arrays)[0]
        np.testing.assert_array_equal(r.load(m), arrays[m])


def test_top_level_split_folders_are_not_stripped(tmp_path):
    p = tmp_path / "s.zip"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("test_seen/scene_0100/realsense/suction/0000.npz", H.npz_bytes(np.zeros((0, 7))))
        z.writestr("test_seen/readme.txt", b"hi")
    with open_submission(p) as r:
        assert r.prefix == "" and r.members() == ["test_seen/readme.txt",
                                                  "test_seen/scene_0100/realsense/suction/0000.npz"]


def test_zip_directory_entries_and_tar_dot_prefix(tmp_path):
    member = view_member(100, "realsense", 0)
    arr = H.valid_rows(2)
    zp = tmp_path / "d.zip"
    with zipfile.ZipFile(zp, "w") as z:
        z.writestr("test_seen/", b"")
        z.writestr("test_seen/scene_0100/", b"")
        z.writestr(member, H.npz_bytes(arr))
    with open_submission(zp) as r:
        assert r.members() == [member]
    tp = tmp_path / "d.tar.gz"
    data = H.npz_bytes(arr)
    with tarfile.open(tp, "w:gz") as t:
        d = tarfile.TarInfo("./test_seen")
        d.type = tarfile.DIRTYPE
        t.addfile(d)
        info = tarfile.TarInfo("./" + member)
        info.size = len(data)
        t.addfile(info, io.BytesIO(data))
    with open_submission(tp) as r:
        assert r.members() == [member]
        np.testing.assert_array_equal(r.load(member), arr)


def test_view_member_paths():
    assert view_member(100, "realsense", 0) == "test_seen/scene_0100/realsense/suction/0000.npz"
    assert view_member(129, "kinect", 255) == "test_seen/scene_0129/kinect/suction/0255.npz"
    assert view_member(130, "realsense", 7) == "test_similar/scene_0130/realsense/suction/0007.npz"
    assert view_member(189, "kinect", 12) == "test_novel/scene_0189/kinect/suction/0012.npz"
    assert view_member(5, "kinect", 1) == "train/scene_0005/kinect/suction/0001.npz"
    assert view_member(100, "realsense", 3, split="test_novel") == "test_novel/scene_0100/realsense/suction/0003.npz"
    with pytest.raises(ValueError):
        view_member(190, "realsense", 0)


def test_parse_member_round_trip_and_rejections():
    for s, c, v in [(100, "realsense", 0), (145, "kinect", 255), (189, "realsense", 9999)]:
        m = view_member(s, c, v)
        assert parse_member(m) == (m.split("/")[0], s, c, v)
    assert parse_member("any_split/scene_0100/anycam/suction/0001.npz") == ("any_split", 100, "anycam", 1)
    for bad in [
        "test_seen/scene_0100/realsense/suction/0000.npy",
        "test_seen/scene_0100/realsense/suction/000.npz",
        "test_seen/scene_0100/realsense/suction/00000.npz",
        "test_seen/scene_0100/realsense/suction/abcd.npz",
        "test_seen/scene_100/realsense/suction/0000.npz",
        "test_seen/scene_01000/realsense/suction/0000.npz",
        "test_seen/scene_0100/realsense/grasp/0000.npz",
        "test_seen/scene_0100/realsense/0000.npz",
        "top/test_seen/scene_0100/realsense/suction/0000.npz",
        "readme.txt",
        "",
    ]:
        assert parse_member(bad) is None, bad


@pytest.mark.parametrize("kind", ["folder", "zip", "tar.gz"])
def test_non_npz_member_raises_submission_error_with_name(tmp_path, kind):
    root = tmp_path / "d"
    good = view_member(100, "realsense", 0)
    bad = view_member(100, "realsense", 1)
    H.save_member(root, good, H.valid_rows(2))
    (root / bad).write_bytes(b"definitely not an npz file")
    with open_submission(_archive(kind, root, tmp_path)) as r:
        r.load(good)
        with pytest.raises(SubmissionError) as exc:
            r.load(bad)
        assert bad in str(exc.value)
        with pytest.raises(SubmissionError) as exc:
            r.load(view_member(100, "realsense", 2))
        assert view_member(100, "realsense", 2) in str(exc.value)


def test_load_npz_array_errors():
    with pytest.raises(SubmissionError, match="x.npz.*no array 'arr_0'.*foo"):
        load_npz_array(_savez_named(foo=np.zeros(3)), "x.npz")
    obj = np.empty(2, dtype=object)
    with pytest.raises(SubmissionError, match="y.npz"):
        load_npz_array(H.npz_bytes(obj), "y.npz")  # pickled object array: refused
    with pytest.raises(SubmissionError, match="z.npz"):
        load_npz_array(b"", "z.npz")
    # a plain .npy payload is not an .npz
    buf = io.BytesIO()
    np.save(buf, np.zeros(3))
    with pytest.raises(SubmissionError, match="w.npz"):
        load_npz_array(buf.getvalue(), "w.npz")
    np.testing.assert_array_equal(load_npz_array(H.npz_bytes(np.arange(3.0)), "ok.npz"), [0, 1, 2])


def _savez_named(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def test_open_submission_errors(tmp_path):
    with pytest.raises(SubmissionError, match="not found"):
        open_submission(tmp_path / "missing")
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\x00\x01 nothing")
    with pytest.raises(SubmissionError, match="junk.bin"):
        open_submission(junk)


def test_reader_is_a_context_manager(dump, tmp_path):
    root, arrays = dump
    arch = H.make_zip(root, tmp_path / "c.zip")
    with open_submission(arch) as r:
        assert isinstance(r, SubmissionReader)
        r.load(sorted(arrays)[0])
    with pytest.raises(Exception):
        r.load(sorted(arrays)[0])  # closed


def test_tar_reader_itself_reads_an_uncompressed_tar(dump, tmp_path):
    """The plain-tar failure above is in the format detection only: TarSubmission reads it fine."""
    root, arrays = dump
    arch = H.make_tar(root, tmp_path / "plain.tar")
    r = TarSubmission(arch)
    try:
        assert r.members() == sorted(arrays)
        for m, a in arrays.items():
            np.testing.assert_array_equal(r.load(m), a)
    finally:
        r.close()
    assert zipfile.is_zipfile(arch)  # why open_submission picks the zip reader


def test_header_check_refuses_before_allocating():
    """A 1 KB npz declaring 20M×7 float64 is refused from its header: nothing near 1 GB is allocated."""
    import struct
    import tracemalloc
    import zipfile

    from evaluator.submission import ArrayLimits, ArrayRefused, read_npy_header

    def npz(shape, descr="<f8", data=b""):
        text = "{'descr': %r, 'fortran_order': False, 'shape': %r, }" % (descr, shape)
        body = text.encode() + b" " * ((64 - (11 + len(text)) % 64) % 64) + b"\n"
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            zf.writestr("arr_0.npy", b"\x93NUMPY\x01\x00" + struct.pack("<H", len(body)) + body + data)
        return buf.getvalue()

    tracemalloc.start()
    try:
        for loader in (read_npy_header, load_npz_array):
            with pytest.raises(ArrayRefused) as exc:
                loader(npz((20_000_000, 7)), "big.npz", ArrayLimits())
            assert exc.value.code == "too_many_rows" and str(exc.value).startswith("big.npz:")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20
    cases = {
        "not_2d": npz((7,)), "too_few_columns": npz((3, 6)), "too_many_columns": npz((3, 65)),
        "non_numeric": npz((3, 7), "<i8"), "bad_header": npz((-1, 7)),
    }
    for code, data in cases.items():
        with pytest.raises(ArrayRefused) as exc:
            read_npy_header(data, "m.npz")
        assert exc.value.code == code, (code, str(exc.value))
    head = read_npy_header(npz((3, 7), "<f4", bytes(84)), "ok.npz")
    assert (head.shape, head.dtype, head.data_bytes) == ((3, 7), "<f4", 84)
    assert load_npz_array(npz((3, 7), "<f4", bytes(84)), "ok.npz", ArrayLimits()).shape == (3, 7)
