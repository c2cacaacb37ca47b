"""The submission validator (PROTOCOL.md §1, §6): one test per rejection rule, the warnings, archive
sources, and the ``suctionboard validate`` command."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluator.submission import view_member
from evaluator.validate import validate_submission
from suctionboard.cli import main
from tests.evaluator import helpers as H

CAM = "realsense"
#: scene id → views: one test_seen and one test_similar scene
SCENES = {100: 2, 130: 2}


def _member(scene: int, view: int, camera: str = CAM, split: str | None = None) -> str:
    return view_member(scene, camera, view, split)


@pytest.fixture()
def dump(tmp_path: Path) -> Path:
    """A valid submission for :data:`SCENES` (tie-free, unit directions)."""
    views = {(s, v): H.valid_rows(8, seed=10 * s + v) for s, nv in SCENES.items() for v in range(nv)}
    return H.write_submission(tmp_path / "dump", views)


def _validate(src, **kw):
    kw.setdefault("camera", CAM)
    kw.setdefault("scenes", SCENES)
    return validate_submission(src, **kw)


def _only_error(report, code):
    """The report's single error finding, which must have ``code``."""
    assert not report.ok
    assert [f.code for f in report.errors] == [code], report.format_text()
    return report.errors[0]


def _assert_lists(finding, members):
    """Every member is named by one of the finding's file entries (entries may add details)."""
    for m in members:
        assert any(entry == m or entry.startswith(m + " ") or m in entry for entry in finding.files), (m, finding)


def _put(dump: Path, arrays: dict[tuple[int, int], np.ndarray]) -> list[str]:
    names = []
    for (s, v), arr in arrays.items():
        names.append(_member(s, v))
        H.save_member(dump, names[-1], arr)
    return names


# --------------------------------------------------------------------------- valid
def test_valid_submission_is_ok(dump):
    r = _validate(dump)
    assert r.ok and r.errors == [] and r.warnings == []
    assert r.counts["expected_views"] == 4 and r.counts["found_views"] == 4 and r.counts["rows"] == 32
    d = r.to_dict()
    assert json.loads(json.dumps(d)) == d and d["ok"] is True
    assert "VALID" in r.format_text() and r.summary() == "valid"


def test_float32_and_extra_columns_are_valid(dump):
    arr = np.hstack([H.valid_rows(6, seed=3), np.ones((6, 2))]).astype(np.float32)
    _put(dump, {(100, 0): arr})
    assert _validate(dump).ok


def test_hidden_files_are_ignored(dump):
    (dump / ".DS_Store").write_bytes(b"junk")
    (dump / "test_seen" / "._0000.npz").write_bytes(b"junk")
    assert _validate(dump).ok


# --------------------------------------------------------------------------- rejections (§6)
def test_missing_views(dump):
    names = [_member(100, 1), _member(130, 0)]
    for n in names:
        (dump / n).unlink()
    f = _only_error(_validate(dump), "missing_views")
    assert f.count == 2
    _assert_lists(f, names)


def test_extra_views(dump):
    names = [_member(100, 2), _member(101, 0), _member(130, 7)]
    for n in names:
        H.save_member(dump, n, H.valid_rows(3))
    f = _only_error(_validate(dump), "extra_views")
    assert f.count == 3
    _assert_lists(f, names)


def test_wrong_key(dump):
    names = [_member(100, 0), _member(130, 1)]
    for n in names:
        H.save_member(dump, n, suctions=H.valid_rows(3))
    f = _only_error(_validate(dump), "wrong_key")
    assert f.count == 2
    _assert_lists(f, names)


def test_not_2d(dump):
    names = _put(dump, {(100, 0): np.zeros(7), (100, 1): np.zeros((2, 3, 7)), (130, 0): np.float64(1.0)})
    f = _only_error(_validate(dump), "not_2d")
    assert f.count == 3
    _assert_lists(f, names)


def test_too_few_columns(dump):
    names = _put(dump, {(100, 0): H.valid_rows(5)[:, :6], (130, 1): np.zeros((3, 1))})
    f = _only_error(_validate(dump), "too_few_columns")
    assert f.count == 2
    _assert_lists(f, names)


def test_empty_array_with_too_few_columns_is_rejected(dump):
    names = _put(dump, {(100, 0): np.zeros((0, 3))})
    f = _only_error(_validate(dump), "too_few_columns")
    _assert_lists(f, names)


def test_non_numeric_strings(dump):
    names = _put(dump, {(100, 0): np.full((4, 7), "abc", dtype="<U3"), (130, 0): np.full((4, 7), b"ab", dtype="S2")})
    f = _only_error(_validate(dump), "non_numeric")
    assert f.count == 2
    _assert_lists(f, names)


def test_complex_array_is_non_numeric(dump):
    names = _put(dump, {(100, 1): H.valid_rows(4).astype(np.complex128)})
    f = _only_error(_validate(dump), "non_numeric")
    assert f.count == 1
    _assert_lists(f, names)


def test_object_array_is_rejected_as_unreadable(dump):
    # np.savez pickles object arrays; submissions are loaded without pickles
    arr = np.empty((2, 7), dtype=object)
    arr[:] = 1.0
    names = _put(dump, {(130, 1): arr})
    f = _only_error(_validate(dump), "unreadable")
    assert f.count == 1
    _assert_lists(f, names)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite(dump, value):
    a = H.valid_rows(6, seed=1)
    a[2, 0] = value
    b = H.valid_rows(6, seed=2)
    b[0, 5] = value
    b[4, 6] = value
    names = _put(dump, {(100, 0): a, (130, 1): b})
    f = _only_error(_validate(dump), "non_finite")
    assert f.count == 2
    _assert_lists(f, names)
    assert any("(2 rows)" in e for e in f.files)


def test_non_finite_beyond_column_6_is_ignored(dump):
    a = np.hstack([H.valid_rows(6, seed=1), np.full((6, 1), np.nan)])
    _put(dump, {(100, 0): a})
    assert _validate(dump).ok


def test_too_many_rows(dump):
    names = _put(dump, {(100, 0): H.valid_rows(11, seed=1), (130, 0): H.valid_rows(40, seed=2)})
    _put(dump, {(100, 1): H.valid_rows(10, seed=3)})  # exactly at the cap: fine
    r = _validate(dump, max_rows=10)
    f = _only_error(r, "too_many_rows")
    assert f.count == 2 and "10" in f.message
    _assert_lists(f, names)
    assert r.counts["max_rows"] == 10
    # the default cap is 4096
    _put(dump, {(100, 0): H.valid_rows(4097, seed=4)})
    f = _only_error(_validate(dump), "too_many_rows")
    assert f.count == 1 and "4096" in f.message


def test_zero_direction(dump):
    a = H.valid_rows(5, seed=1)
    a[3, 1:4] = 0.0
    names = _put(dump, {(130, 1): a})
    f = _only_error(_validate(dump), "zero_direction")
    assert f.count == 1
    _assert_lists(f, names)


def test_non_unit_direction(dump):
    a = H.valid_rows(5, seed=1)
    a[1, 1:4] *= 2.0
    b = H.valid_rows(5, seed=2)
    b[0, 1:4] *= 0.5
    names = _put(dump, {(100, 0): a, (130, 0): b})
    f = _only_error(_validate(dump), "non_unit_direction")
    assert f.count == 2
    _assert_lists(f, names)


def test_direction_norm_tolerance_is_1e_3(dump):
    a = H.valid_rows(5, seed=1)
    a[1, 1:4] *= 1.0 + 5e-4
    a[2, 1:4] *= 1.0 - 5e-4
    _put(dump, {(100, 0): a})
    assert _validate(dump).ok
    a[3, 1:4] *= 1.0 + 2e-3
    _put(dump, {(100, 0): a})
    f = _only_error(_validate(dump), "non_unit_direction")
    assert f.count == 1


def test_unexpected_file_names(dump):
    names = [
        "readme.txt",
        "test_seen/scene_0100/realsense/suction/0000.npy",
        "test_seen/scene_0100/realsense/suction/00001.npz",
        "test_seen/scene_100/realsense/suction/0001.npz",
        "test_seen/scene_0100/realsense/0000.npz",
        "test_seen/scene_0100/webcam/suction/0000.npz",
    ]
    for n in names:
        H.save_member(dump, n, H.valid_rows(2))
    f = _only_error(_validate(dump), "unexpected_files")
    assert f.count == len(names)
    _assert_lists(f, names)


def test_wrong_split_folder(dump):
    right = _member(100, 1)
    wrong = _member(100, 1, split="test_novel")
    (dump / wrong).parent.mkdir(parents=True)
    (dump / right).rename(dump / wrong)
    r = _validate(dump)
    assert not r.ok
    codes = {f.code: f for f in r.errors}
    assert set(codes) == {"wrong_split", "missing_views"}
    assert codes["wrong_split"].count == 1 and codes["missing_views"].count == 1
    _assert_lists(codes["wrong_split"], [wrong])
    assert "test_seen" in codes["wrong_split"].files[0]
    _assert_lists(codes["missing_views"], [right])


def test_several_problems_reported_together(dump):
    (dump / _member(100, 0)).unlink()
    bad = H.valid_rows(5)
    bad[0, 0] = np.nan
    _put(dump, {(130, 0): bad, (130, 1): np.zeros(7)})
    r = _validate(dump)
    assert {f.code for f in r.errors} == {"missing_views", "non_finite", "not_2d"}
    text = r.format_text()
    assert "INVALID" in text and _member(100, 0) in text and _member(130, 1) in text


def test_listed_files_are_capped_but_count_is_exact(tmp_path):
    scenes = {100: 30}
    views = {(100, v): H.valid_rows(3, seed=v)[:, :5] for v in range(30)}
    d = H.write_submission(tmp_path / "d", views)
    r = _validate(d, scenes=scenes)
    f = _only_error(r, "too_few_columns")
    assert f.count == 30 and 0 < len(f.files) < 30
    assert f"and {30 - len(f.files)} more" in r.format_text()


# --------------------------------------------------------------------------- warnings
def test_tied_scores_warn(dump):
    a = H.valid_rows(6, seed=1)
    a[4, 0] = a[1, 0]
    a[5, 0] = a[1, 0]
    names = _put(dump, {(130, 0): a})
    r = _validate(dump)
    assert r.ok
    assert [w.code for w in r.warnings] == ["tied_scores"]
    assert r.warnings[0].count == 1
    _assert_lists(r.warnings[0], names)
    assert "(2 tied rows)" in r.warnings[0].files[0]


def test_empty_views_warn(dump):
    names = _put(dump, {(100, 0): np.zeros((0, 7)), (130, 1): np.zeros((0, 9), np.float32)})
    r = _validate(dump)
    assert r.ok
    assert [w.code for w in r.warnings] == ["empty_views"]
    assert r.warnings[0].count == 2
    _assert_lists(r.warnings[0], names)


def test_other_camera_files_warn_and_are_ignored(dump):
    names = [_member(100, 0, camera="kinect"), _member(130, 1, camera="kinect")]
    for n in names:
        H.save_member(dump, n, np.zeros(3))  # content is not even checked
    r = _validate(dump)
    assert r.ok
    assert [w.code for w in r.warnings] == ["other_camera_ignored"]
    assert r.warnings[0].count == 2
    _assert_lists(r.warnings[0], names)
    # validated for kinect instead, the realsense files are the ignored ones and kinect is incomplete
    rk = _validate(dump, camera="kinect")
    assert {f.code for f in rk.errors} == {"not_2d", "missing_views"}
    assert rk.warnings[0].code == "other_camera_ignored" and rk.warnings[0].count == 4


def test_reader_source_progress_and_manifest_splits(dump, tmp_path):
    from evaluator.dataset import Manifest
    from evaluator.submission import open_submission

    calls = []
    with open_submission(H.make_zip(dump, tmp_path / "s.zip")) as reader:
        r = validate_submission(reader, camera=CAM, scenes=SCENES, on_file=lambda i, n: calls.append((i, n)))
        assert r.ok
        reader.load(_member(100, 0))  # a reader passed in is not closed
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    # a manifest can put scene 100 in another split: then its files belong under that folder
    man = Manifest(splits={"train": [], "test_seen": [], "test_similar": [130], "test_novel": [100]})
    r = validate_submission(dump, camera=CAM, scenes=SCENES, manifest=man)
    codes = {f.code: f for f in r.errors}
    assert set(codes) == {"wrong_split", "missing_views"} and codes["wrong_split"].count == 2
    _assert_lists(codes["missing_views"], [_member(100, 0, split="test_novel"), _member(100, 1, split="test_novel")])


def test_unknown_camera_is_an_error(dump):
    r = _validate(dump, camera="webcam")
    assert not r.ok and r.errors[0].code == "bad_camera"


# --------------------------------------------------------------------------- sources
@pytest.fixture()
def messy_dump(dump) -> Path:
    """Valid views plus one of each of several findings (no unreadable files)."""
    (dump / _member(130, 1)).unlink()
    a = H.valid_rows(5, seed=1)
    a[0, 1:4] *= 2
    a[1, 0] = a[2, 0]
    _put(dump, {(100, 1): a, (130, 0): np.zeros((0, 7))})
    H.save_member(dump, _member(100, 0, camera="kinect"), H.valid_rows(2))
    H.save_member(dump, "notes/readme.npz", H.valid_rows(2))
    return dump




@pytest.mark.parametrize("kind", ["zip", "zip-stored",
                                  "tar",
                                  "tar.gz"])
def test_archives_give_the_same_report_as_the_folder(messy_dump, tmp_path, kind):
    if kind.startswith("zip"):
        comp = zipfile.ZIP_STORED if kind == "zip-stored" else zipfile.ZIP_DEFLATED
        arch = H.make_zip(messy_dump, tmp_path / "sub.zip", compression=comp)
    else:
        arch = H.make_tar(messy_dump, tmp_path / f"sub.{kind}", gz=kind == "tar.gz")
    folder = _validate(messy_dump).to_dict()
    assert not folder["ok"] and {f["code"] for f in folder["errors"]} == {
        "missing_views", "non_unit_direction", "unexpected_files"}
    assert {f["code"] for f in folder["warnings"]} == {"tied_scores", "empty_views", "other_camera_ignored"}
    assert _validate(arch).to_dict() == folder


@pytest.mark.parametrize("kind", ["zip", "tar.gz"])
def test_archive_with_single_top_folder_is_accepted(dump, tmp_path, kind):
    if kind == "zip":
        arch = H.make_zip(dump, tmp_path / "sub.zip", top="my_method")
    else:
        arch = H.make_tar(dump, tmp_path / "sub.tgz", top="my_method", gz=True)
    r = _validate(arch)
    assert r.ok, r.format_text()
    assert r.counts == _validate(dump).counts


def test_archive_with_two_top_folders_is_not_stripped(dump, tmp_path):
    arch = H.make_zip(dump, tmp_path / "sub.zip", top="a")
    with zipfile.ZipFile(arch, "a") as z:
        z.writestr("b/test_seen/scene_0100/realsense/suction/0000.npz", H.npz_bytes(H.valid_rows(2)))
    r = _validate(arch)
    assert not r.ok and {f.code for f in r.errors} == {"unexpected_files", "missing_views"}


@pytest.mark.parametrize("content", [b"", b"this is not an archive at all" * 10])
def test_corrupt_archive_gives_a_clear_error(tmp_path, content):
    bad = tmp_path / "sub.zip"
    bad.write_bytes(content)
    r = _validate(bad)
    assert not r.ok and [f.code for f in r.errors] == ["unreadable_submission"]
    assert "sub.zip" in r.errors[0].message


def test_truncated_archives_give_a_clear_error(dump, tmp_path):
    for arch in (H.make_zip(dump, tmp_path / "t.zip"), H.make_tar(dump, tmp_path / "t.tar.gz", gz=True)):
        data = arch.read_bytes()
        arch.write_bytes(data[: len(data) // 2])
        r = _validate(arch)
        assert not r.ok and [f.code for f in r.errors] == ["unreadable_submission"]
        assert arch.name in r.errors[0].message


def test_tar_with_dot_prefix_and_hidden_file_validates_like_the_folder(dump, tmp_path):
    import tarfile

    (dump / ".DS_Store").write_bytes(b"junk")
    arch = tmp_path / "sub.tar.gz"
    with tarfile.open(arch, "w:gz") as t:
        t.add(dump, arcname=".")  # names "./.DS_Store", "./test_seen/..."
    assert _validate(dump).ok
    r = _validate(arch)
    assert r.ok, r.format_text()


def test_missing_source_gives_a_clear_error(tmp_path):
    r = _validate(tmp_path / "nope.zip")
    assert [f.code for f in r.errors] == ["unreadable_submission"] and "nope.zip" in r.errors[0].message


def _corrupt_first_member(arch: Path, at: int, value: int | None = None) -> str:
    """Overwrite the first member's data bytes from offset ``at``: 64 bytes inverted, or one byte
    set to ``value``. Returns the member name."""
    with zipfile.ZipFile(arch) as z:
        info = z.infolist()[0]
    data = bytearray(arch.read_bytes())
    ho = info.header_offset
    start = ho + 30 + int.from_bytes(data[ho + 26:ho + 28], "little") + int.from_bytes(data[ho + 28:ho + 30], "little")
    if value is None:
        for i in range(start + at, start + at + 64):
            data[i] ^= 0xFF
    else:
        data[start + at] = value
    arch.write_bytes(bytes(data))
    return info.filename


def test_corrupt_member_in_stored_zip_is_reported(tmp_path):
    d = H.write_submission(tmp_path / "d", {(100, 0): H.valid_rows(300, 1), (100, 1): H.valid_rows(300, 2)})
    arch = H.make_zip(d, tmp_path / "s.zip", compression=zipfile.ZIP_STORED)
    name = _corrupt_first_member(arch, at=200)  # CRC mismatch
    f = _only_error(_validate(arch, scenes={100: 2}), "unreadable")
    assert f.files == [name]


def test_corrupt_member_in_deflated_zip_is_reported(tmp_path):
    d = H.write_submission(tmp_path / "d", {(100, 0): H.valid_rows(300, 1), (100, 1): H.valid_rows(300, 2)})
    arch = H.make_zip(d, tmp_path / "s.zip", compression=zipfile.ZIP_DEFLATED)
    # first DEFLATE byte 0xFF: BFINAL=1, BTYPE=11 (reserved) → zlib.error "invalid block type"
    name = _corrupt_first_member(arch, at=0, value=0xFF)
    f = _only_error(_validate(arch, scenes={100: 2}), "unreadable")
    assert f.files == [name]


# --------------------------------------------------------------------------- CLI
@pytest.fixture()
def dataset_root(tmp_path: Path) -> Path:
    """A manifest-only dataset folder declaring SCENES' splits and 2 views per scene."""
    root = tmp_path / "data"
    H.write_manifest(root, {"train": [], "test_seen": [100], "test_similar": [130], "test_novel": []}, 2)
    return root


def test_cli_validate_exit_codes_and_json(dump, dataset_root, capsys):
    base = ["validate", "--dump", str(dump), "--camera", CAM, "--root", str(dataset_root)]
    assert main(base) == 0
    assert "VALID" in capsys.readouterr().out
    assert main(base + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True and out["counts"]["expected_views"] == 4 and out["camera"] == CAM

    (dump / _member(130, 0)).unlink()
    assert main(base + ["--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False
    assert out["errors"][0]["code"] == "missing_views" and out["errors"][0]["files"] == [_member(130, 0)]
    assert main(base) == 1
    text = capsys.readouterr().out
    assert "INVALID" in text and _member(130, 0) in text
    # restricting to scene 100 turns scene 130's remaining file into an extra view
    assert main(base + ["--scenes", "100", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert [e["code"] for e in out["errors"]] == ["extra_views"]
    assert out["errors"][0]["files"] == [_member(130, 1)] and out["counts"]["expected_views"] == 2


def test_cli_validate_max_rows_and_archive(dump, dataset_root, tmp_path, capsys):
    arch = H.make_tar(dump, tmp_path / "d.tar.gz", gz=True)
    base = ["validate", "--dump", str(arch), "--camera", CAM, "--root", str(dataset_root), "--json"]
    assert main(base) == 0
    capsys.readouterr()
    assert main(base + ["--max-rows", "7"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert [e["code"] for e in out["errors"]] == ["too_many_rows"] and out["errors"][0]["count"] == 4
    assert out["counts"]["max_rows"] == 7


def test_cli_validate_unreadable_dump(dataset_root, tmp_path, capsys):
    bad = tmp_path / "x.zip"
    bad.write_bytes(b"garbage")
    assert main(["validate", "--dump", str(bad), "--camera", CAM, "--root", str(dataset_root), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["errors"][0]["code"] == "unreadable_submission"


def test_encrypted_zip_member_is_reported(tmp_path):
    d = H.write_submission(tmp_path / "d", {(100, 0): H.valid_rows(5)})
    arch = H.make_zip(d, tmp_path / "e.zip", compression=zipfile.ZIP_STORED)
    data = bytearray(arch.read_bytes())
    data[6] |= 0x1  # general-purpose flag bit 0 (encrypted), local header ...
    central = data.rfind(b"PK\x01\x02")
    data[central + 8] |= 0x1  # ... and central directory
    arch.write_bytes(bytes(data))
    f = _only_error(_validate(arch, scenes={100: 1}), "unreadable")
    assert f.files == [_member(100, 0)]
