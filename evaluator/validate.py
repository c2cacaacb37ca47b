"""The submission validator (PROTOCOL.md §6): one function, used by the CLI, the upload path and
the worker. It reads every view file once and returns a structured report naming files and counts.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import protocol as P
from .submission import (ArrayLimits, ArrayRefused, SubmissionError, SubmissionReader, open_submission, parse_member,
                         view_member)

MAX_LISTED_FILES = 20
SUMMARY_FILES = 3  # files named per error kind in the one-line summary


@dataclass
class Finding:
    """One kind of problem: a stable ``code``, a human message, how many files, and the first files."""

    code: str
    message: str
    count: int
    files: list[str] = field(default_factory=list)


@dataclass
class ValidationReport:
    errors: list[Finding] = field(default_factory=list)
    warnings: list[Finding] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    camera: str = ""

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_dict(self) -> dict:
        return {
            "ok": self.ok,
            "camera": self.camera,
            "errors": [asdict(f) for f in self.errors],
            "warnings": [asdict(f) for f in self.warnings],
            "counts": dict(self.counts),
        }

    def summary(self) -> str:
        """One line naming every error kind, its count and its first files (a submission's status reason)."""
        if self.ok:
            return "valid"
        return "; ".join(f.message + (f" ({', '.join(f.files[:SUMMARY_FILES])}{', ...' if f.count > SUMMARY_FILES else ''})"
                                      if f.files else "") for f in self.errors)

    def format_text(self) -> str:
        lines = [f"Submission {'VALID' if self.ok else 'INVALID'} for camera {self.camera}: "
                 + ", ".join(f"{k}={v}" for k, v in self.counts.items())]
        for label, items in (("ERROR", self.errors), ("WARNING", self.warnings)):
            for f in items:
                lines.append(f"{label} [{f.code}] {f.message}")
                for name in f.files:
                    lines.append(f"    {name}")
                if f.count > len(f.files):
                    lines.append(f"    ... and {f.count - len(f.files)} more")
        return "\n".join(lines)


class _Collector:
    def __init__(self) -> None:
        self.items: dict[str, tuple[str, list[str], int]] = {}

    def add(self, code: str, what: str, name: str, n: int = 1) -> None:
        _, files, count = self.items.get(code, (what, [], 0))
        if len(files) < MAX_LISTED_FILES:
            files.append(name)
        self.items[code] = (what, files, count + n)

    def findings(self) -> list[Finding]:
        out = []
        for code, (what, files, count) in self.items.items():
            out.append(Finding(code, what.format(n=count), count, files))
        return out


_ERR = {
    "unexpected_files": "{n} file(s) do not follow the layout <split>/scene_XXXX/<camera>/suction/XXXX.npz",
    "wrong_split": "{n} file(s) sit under the wrong split folder for their scene",
    "missing_views": "{n} expected view file(s) are missing",
    "extra_views": "{n} view file(s) are not part of the evaluated scenes/views",
    "unreadable": "{n} file(s) are not readable .npz files",
    "wrong_key": "{n} file(s) lack the array key 'arr_0'",
    "not_2d": "{n} file(s) hold an array that is not 2-D",
    "too_few_columns": "{n} file(s) have fewer than 7 columns (score, direction×3, point×3)",
    "non_numeric": "{n} file(s) hold an array whose dtype is not float16, float32 or float64",
    "too_many_columns": "{n} file(s) have more columns than the limit",
    "bomb": "{n} file(s) expand far more than they compress (refused before reading)",
    "bad_header": "{n} file(s) have an invalid or oversized .npy header",
    "too_large": "{n} file(s) are larger than any valid view file",
    "non_finite": "{n} file(s) contain NaN or Inf in columns 0-6",
    "too_many_rows": "{n} file(s) have more rows than the limit",
    "zero_direction": "{n} file(s) contain zero-length directions",
    "non_unit_direction": "{n} file(s) contain directions whose norm differs from 1 by more than 1e-3",
}
_WARN = {
    "tied_scores": "{n} view(s) contain tied scores (ties are broken by row order)",
    "empty_views": "{n} view(s) have no suctions (they score 0)",
    "other_camera_ignored": "{n} file(s) of another camera are ignored",
}


def validate_submission(source: str | Path | SubmissionReader, *, camera: str, scenes: Mapping[int, int],
                        max_rows: int = P.DEFAULT_MAX_ROWS, manifest=None, max_members: int = P.MAX_ARCHIVE_MEMBERS,
                        on_file: Callable[[int, int], None] | None = None,
                        on_rows: Callable[[int, int, np.ndarray], None] | None = None) -> ValidationReport:
    """Validate a submission for one camera against the expected ``scenes`` (scene id → views).

    ``manifest`` maps scenes to split folders (official ranges without one). ``on_file(done, total)``
    reports progress. ``max_members`` bounds the entries of a zip's directory (listed streamed, before
    anything else). ``on_rows(scene_id, view, array)`` receives every view's array that passed
    its content checks, as read (the worker's view store is written from it: one pass serves the
    validator and the scorer); the array is the reader's and must not be modified. Never raises
    for bad content: every problem becomes a finding.
    """
    report = ValidationReport(camera=camera)
    errs, warns = _Collector(), _Collector()
    split_of = manifest.split_of if manifest is not None else P.split_of_scene
    if camera not in P.CAMERAS:
        report.errors.append(Finding("bad_camera", f"unknown camera {camera!r}; expected one of {', '.join(P.CAMERAS)}", 1))
        return report
    try:
        reader = source if isinstance(source, SubmissionReader) else open_submission(source, max_members=max_members)
    except SubmissionError as exc:
        report.errors.append(Finding("unreadable_submission", str(exc), 1))
        return report
    close = not isinstance(source, SubmissionReader)
    try:
        expected = {view_member(s, camera, v, split_of(s)) for s, nv in scenes.items() for v in range(nv)}
        present: set[str] = set()
        to_check: list[str] = []
        view_of: dict[str, tuple[int, int]] = {}
        for m in reader.members():
            parsed = parse_member(m)
            if parsed is None:
                if m.split("/")[-1].startswith(".") or m.endswith("/") or m.startswith("__MACOSX/"):
                    continue  # hidden files such as .DS_Store and macOS metadata are ignored
                errs.add("unexpected_files", _ERR["unexpected_files"], m)
                continue
            split, scene, cam, view = parsed
            if cam != camera:
                if cam in P.CAMERAS:
                    warns.add("other_camera_ignored", _WARN["other_camera_ignored"], m)
                else:
                    errs.add("unexpected_files", _ERR["unexpected_files"], m)
                continue
            try:
                expected_split = split_of(scene)
            except ValueError:  # a scene id outside the benchmark altogether
                errs.add("extra_views", _ERR["extra_views"], m)
                continue
            if split != expected_split:
                errs.add("wrong_split", _ERR["wrong_split"], f"{m} (scene {scene} belongs to {expected_split})")
                continue
            if m not in expected:
                errs.add("extra_views", _ERR["extra_views"], m)
                continue
            present.add(m)
            to_check.append(m)
            view_of[m] = (scene, view)
        for m in sorted(expected - present):
            errs.add("missing_views", _ERR["missing_views"], m)

        rows_total = 0
        limits = ArrayLimits(max_rows=max_rows)
        for i, m in enumerate(to_check):
            if on_file is not None:
                on_file(i + 1, len(to_check))
            try:
                arr = reader.load(m, limits)  # headers checked before any allocation
            except ArrayRefused as exc:
                code = exc.code if exc.code in _ERR else "unreadable"
                errs.add(code, _ERR[code], m if code == "unreadable" else str(exc))
                continue
            except SubmissionError:
                errs.add("unreadable", _ERR["unreadable"], m)
                continue
            n, passed = _check_array(arr, m, max_rows, errs, warns)
            rows_total += n
            if passed and on_rows is not None:
                on_rows(*view_of[m], arr)
        report.counts = {
            "expected_views": len(expected),
            "found_views": len(present),
            "checked_files": len(to_check),
            "rows": rows_total,
            "max_rows": max_rows,
        }
    finally:
        if close:
            reader.close()
    report.errors = errs.findings()
    report.warnings = warns.findings()
    for f in report.errors:
        if f.code == "too_many_rows":
            f.message = f"{f.count} file(s) have more than {max_rows} rows"
    return report


def check_rows(arr: np.ndarray, name: str, max_rows: int = P.DEFAULT_MAX_ROWS) -> list[Finding]:
    """The validator's content checks of ONE view's array (shape, dtype, finite, unit directions):
    the errors found, each naming ``name`` (empty: the rows are valid). For the 3-D view."""
    errs, warns = _Collector(), _Collector()
    _check_array(arr, name, max_rows, errs, warns)
    return errs.findings()


def _check_array(arr: np.ndarray, name: str, max_rows: int, errs: _Collector,
                 warns: _Collector) -> tuple[int, bool]:
    """Content checks of one view's array: ``(rows counted, no error found)``.

    Every decision equals the one made on a float64 copy of columns 0-6 (the protocol's reading):
    finiteness and score ties are decided on the submitted float16/32/64 values (widening to
    float64 is exact and order-preserving, so NaN/Inf and equal pairs are the same), the norms in
    float64 as ``(x² + y²) + z²``, the order in which numpy sums the rows of an (N, 3) float64 copy
    (same bits: ``tests/evaluator/test_validate_fast.py`` compares with that reading at the edges).
    Ties: adjacent equal values of the sorted finite scores (= size − ``np.unique`` size).
    """
    if arr.ndim != 2:
        errs.add("not_2d", _ERR["not_2d"], f"{name} (shape {arr.shape})")
        return 0, False
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_) or np.iscomplexobj(arr):
        errs.add("non_numeric", _ERR["non_numeric"], f"{name} (dtype {arr.dtype})")
        return 0, False
    n, c = arr.shape
    if c < P.MIN_COLUMNS:
        errs.add("too_few_columns", _ERR["too_few_columns"], f"{name} (shape {arr.shape})")
        return n, False
    if n == 0:
        warns.add("empty_views", _WARN["empty_views"], name)
        return 0, True
    ok = True
    if n > max_rows:
        errs.add("too_many_rows", _ERR["too_many_rows"], f"{name} ({n} rows)")
        ok = False
    a = arr[:, : P.MIN_COLUMNS]
    if a.dtype.kind != "f" or a.dtype.itemsize > 8:  # ints, bools, long double: the float64 copy itself
        a = a.astype(np.float64)
    all_finite = bool(np.isfinite(a).all())  # one pass; the rows only when some are not
    finite = None if all_finite else np.isfinite(a).all(axis=1)
    if finite is not None:
        errs.add("non_finite", _ERR["non_finite"], f"{name} ({int((~finite).sum())} rows)")
        ok = False
    rows = a if finite is None else a[finite]
    d = np.empty((3, rows.shape[0]))  # direction components as float64 rows: x, y, z
    d[...] = rows[:, 1:4].T
    sq = d[0] * d[0]
    sq += d[1] * d[1]
    sq += d[2] * d[2]  # (x² + y²) + z², the order of the row sum over a (N, 3) float64 copy
    norm = np.sqrt(sq)
    zero = norm == 0
    if zero.any():
        errs.add("zero_direction", _ERR["zero_direction"], f"{name} ({int(zero.sum())} rows)")
        ok = False
    off = ~zero & (np.abs(norm - 1.0) > P.DIRECTION_NORM_TOL)
    if off.any():
        errs.add("non_unit_direction", _ERR["non_unit_direction"],
                 f"{name} ({int(off.sum())} rows, norms {norm[off].min():.4g}..{norm[off].max():.4g})")
        ok = False
    s = np.sort(rows[:, 0])
    tied = int(np.count_nonzero(s[1:] == s[:-1]))
    if tied:
        warns.add("tied_scores", _WARN["tied_scores"], f"{name} ({tied} tied rows)")
    return n, ok
