"""The faster content checks make the same decisions as the float64 reading they replace, and the
``on_rows`` hook sees exactly the views that passed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluator import protocol as P
from evaluator.submission import parse_member, view_member
from evaluator.validate import _check_array, _Collector, validate_submission
from tests.evaluator import helpers as H


def _reference_check(arr: np.ndarray, name: str, max_rows: int, errs: _Collector, warns: _Collector) -> int:
    """The validator's content checks before they were sped up (columns 0-6 as float64, np.unique)."""
    n, c = arr.shape
    if n == 0:
        warns.add("empty_views", "{n} empty", name)
        return 0
    if n > max_rows:
        errs.add("too_many_rows", "{n} rows", f"{name} ({n} rows)")
    a = arr[:, : P.MIN_COLUMNS].astype(np.float64)
    finite = np.isfinite(a).all(axis=1)
    if not finite.all():
        errs.add("non_finite", "{n} nf", f"{name} ({int((~finite).sum())} rows)")
    d = a[finite, 1:4]
    norm = np.sqrt((d * d).sum(axis=1))
    zero = norm == 0
    if zero.any():
        errs.add("zero_direction", "{n} zero", f"{name} ({int(zero.sum())} rows)")
    off = ~zero & (np.abs(norm - 1.0) > P.DIRECTION_NORM_TOL)
    if off.any():
        errs.add("non_unit_direction", "{n} off",
                 f"{name} ({int(off.sum())} rows, norms {norm[off].min():.4g}..{norm[off].max():.4g})")
    s = a[finite, 0]
    if s.size != np.unique(s).size:
        warns.add("tied_scores", "{n} ties", f"{name} ({s.size - np.unique(s).size} tied rows)")
    return n


def _hard_rows(rng: np.random.Generator, n: int, dtype: str) -> np.ndarray:
    """Rows at the knife edges: norms a few ulps either side of 1 ± tol, zeros, NaN/Inf, ±0 and tied scores."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    edge = 1.0 + P.DIRECTION_NORM_TOL * rng.choice([-1.0, 1.0], size=n)
    scale = np.where(rng.random(n) < 0.5, edge * (1 + rng.integers(-4, 5, size=n) * np.finfo(dtype).eps), 1.0)
    d *= scale[:, None]
    out = np.column_stack([rng.integers(0, n // 3 + 1, size=n) / 7.0, d, rng.normal(size=(n, 3)),
                           rng.normal(size=(n, 2))]).astype(dtype)
    k = rng.integers(0, n, size=4)
    out[k[0], 1:4] = 0.0
    out[k[1], rng.integers(0, 7)] = np.nan
    out[k[2], rng.integers(0, 7)] = np.inf
    out[k[3], 0] = -0.0
    out[(k[3] + 1) % n, 0] = 0.0
    return out


@pytest.mark.parametrize("dtype", ["<f2", "<f4", ">f4", "<f8"])
@pytest.mark.parametrize("order", ["C", "F"])
def test_fast_checks_decide_like_the_float64_reading(dtype: str, order: str) -> None:
    rng = np.random.default_rng(len(dtype) * 7 + (order == "F"))
    for trial in range(40):
        arr = _hard_rows(rng, int(rng.integers(1, 300)), dtype)
        arr = np.asfortranarray(arr) if order == "F" else arr
        if trial % 5 == 0:  # also clean arrays (the fast all-finite path)
            arr = np.asarray(H.valid_rows(50, seed=trial), dtype=dtype, order=order)
        got_e, got_w, ref_e, ref_w = _Collector(), _Collector(), _Collector(), _Collector()
        n, ok = _check_array(arr, "m", 200, got_e, got_w)
        assert n == _reference_check(arr, "m", 200, ref_e, ref_w)
        assert ok == (not ref_e.items)
        assert {k: (v[1], v[2]) for k, v in got_e.items.items()} == {k: (v[1], v[2]) for k, v in ref_e.items.items()}
        assert {k: (v[1], v[2]) for k, v in got_w.items.items()} == {k: (v[1], v[2]) for k, v in ref_w.items.items()}


def test_fast_checks_see_the_edges_the_test_builds() -> None:
    """The knife-edge generator does produce every finding (else the comparison above proves little)."""
    rng = np.random.default_rng(3)
    seen: set[str] = set()
    for _ in range(20):
        errs, warns = _Collector(), _Collector()
        _check_array(_hard_rows(rng, 200, "<f8"), "m", 150, errs, warns)
        seen |= set(errs.items) | set(warns.items)
    assert seen >= {"too_many_rows", "non_finite", "zero_direction", "non_unit_direction", "tied_scores"}


@pytest.mark.parametrize("member", [
    "test_seen/scene_0100/realsense/suction/0003.npz", "./test_seen/scene_0100/realsense/suction/0003.npz",
    "test_seen//scene_0100/realsense/suction/0003.npz", "test_seen/scene_0100/realsense/suction/0003.npz/",
    "/test_seen/scene_0100/realsense/suction/0003.npz", "test_seen/scene_100/realsense/suction/0003.npz",
    "test_seen/scene_0100/realsense/suction/003.npz", "a/test_seen/scene_0100/realsense/suction/0003.npz",
    "test_seen/scene_0100/./realsense/suction/0003.npz", "test_seen/scene_0100/realsense/suction/0003.npy",
])
def test_parse_member_reads_paths_like_pathlib(member: str) -> None:
    from pathlib import PurePosixPath

    parts = PurePosixPath(member).parts
    ok = (len(parts) == 5 and parts[3] == "suction" and parts[4].endswith(".npz") and parts[1].startswith("scene_")
          and len(parts[1]) == 10 and parts[1][6:].isdigit() and len(parts[4]) == 8 and parts[4][:4].isdigit())
    expected = (parts[0], int(parts[1][6:]), parts[2], int(parts[4][:4])) if ok else None
    assert parse_member(member) == expected


def test_on_rows_gets_exactly_the_views_that_passed(tmp_path: Path) -> None:
    views = {(100, v): H.valid_rows(6, seed=v) for v in range(4)}
    bad = views[(100, 2)].copy()
    bad[0, 1:4] *= 2.0  # not a unit direction
    views[(100, 2)] = bad
    views[(100, 3)] = np.zeros((0, 7))  # empty: a warning, passes
    dump = H.write_submission(tmp_path / "dump", views)
    got: list[tuple[int, int, np.ndarray]] = []
    report = validate_submission(dump, camera="realsense", scenes={100: 4}, on_rows=lambda s, v, a: got.append((s, v, a)))
    assert [f.code for f in report.errors] == ["non_unit_direction"]
    assert [(s, v) for s, v, _ in got] == [(100, 0), (100, 1), (100, 3)]
    for s, v, a in got:
        assert np.array_equal(a, views[(s, v)])
    assert parse_member(view_member(100, "realsense", 3)) == ("test_seen", 100, "realsense", 3)
