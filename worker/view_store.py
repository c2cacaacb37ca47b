"""The per-run view store: the rows the validator read and passed, for the scorer to read back
instead of re-opening and re-parsing the archive (one pass serves both).

Layout, under ``<archives_dir>/.views/<submission id, 8 digits>/``::

    run-<run>/manifest.json          written last: what makes the store valid
    run-<run>/scene_XXXX.rows        every view's columns 0-6, C order, little-endian, as submitted
    run-<run>/scene_XXXX.idx.npy     per view: view id, byte offset, rows, item size, CRC-32
    .tmp-run-<run>-<pid>-<hex>/      a store being written (renamed to ``run-<run>`` when complete)

Each view keeps the float type it was submitted in (float16/32/64; anything else float64): the
scorer's ``astype(np.float64)`` of columns 0-6 then gives the very values the archive would, so
the results are bit-identical. Only columns 0-6 are stored (the scorer reads nothing else).

Written streaming, view by view (one view's rows in memory at a time), into the temporary folder;
the folder is renamed only after its manifest is written, so a writer killed at any point leaves
no ``run-<run>`` folder, only a temporary one the scorer never reads. A store is used only if
its manifest names the same submission, run and archive (name, size, mtime) and every file has
the size it names; every view's bytes are checked against their CRC-32 when read. Anything else
(missing, partial, stale, corrupt, from another run) is ignored: the scorer reads the archive.

Disk: at most the archive's own size (the writer gives up, leaving no store, when the rows would
exceed it; a highly compressed archive is then scored from the archive as before).
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import time
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaluator import protocol as P

log = logging.getLogger(__name__)

FORMAT = 1
STORE_DIRNAME = ".views"
MANIFEST = "manifest.json"
#: stores older than this (seconds since their folder last changed) are orphans for the sweep
ORPHAN_AGE_S = 24 * 3600
#: the sweep leaves folders younger than this alone (a run may have started after it looked)
SWEEP_GRACE_S = 120
INDEX_DTYPE = np.dtype([("view", "<i8"), ("offset", "<i8"), ("rows", "<i8"), ("itemsize", "<i8"), ("crc", "<i8")])
_STORED_FLOATS = {2: np.dtype("<f2"), 4: np.dtype("<f4"), 8: np.dtype("<f8")}


class StoreCorrupt(Exception):
    """A view's stored bytes do not match the store's index (the caller falls back to the archive)."""


def store_root(archives_dir: Path) -> Path:
    """The folder holding every view store (inside the archives folder: same filesystem, shared)."""
    return Path(archives_dir) / STORE_DIRNAME


def submission_dir(root: Path, submission_id: int) -> Path:
    return root / f"{int(submission_id):08d}"


def run_dir(root: Path, submission_id: int, run: int) -> Path:
    """The folder of a complete store of one run."""
    return submission_dir(root, submission_id) / f"run-{int(run)}"


def _scene_name(scene_id: int) -> str:
    return f"scene_{int(scene_id):04d}"


def _archive_identity(archive: Path) -> dict[str, int | str]:
    st = Path(archive).stat()
    return {"name": Path(archive).name, "size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def _stored(arr: np.ndarray) -> np.ndarray:
    """Columns 0-6 of a view as stored: C order, little-endian, its own float size (else float64)."""
    dtype = _STORED_FLOATS.get(arr.dtype.itemsize) if arr.dtype.kind == "f" else None
    return np.ascontiguousarray(arr[:, : P.MIN_COLUMNS], dtype=dtype or np.dtype("<f8"))


class ViewStoreWriter:
    """Writes one run's store while the validator reads the archive (:meth:`add` per passed view),
    then :meth:`commit` (validation passed) or :meth:`abort`. Never raises for disk problems: the
    store is given up (logged) and the run is scored from the archive."""

    def __init__(self, root: Path, submission_id: int, run: int, archive: Path, *,
                 max_bytes: int | None = None) -> None:
        self.root, self.submission_id, self.run, self.archive = Path(root), int(submission_id), int(run), Path(archive)
        self.identity = _archive_identity(self.archive)
        #: bound of the rows' bytes (default: the archive's size)
        self.max_bytes = int(self.identity["size"]) if max_bytes is None else int(max_bytes)
        self.bytes = 0
        self.given_up: str | None = None
        self._scene: int | None = None
        self._fh = None
        self._offset = 0
        self._index: list[tuple[int, int, int, int, int]] = []
        self._scenes: dict[str, dict[str, int]] = {}
        self.tmp = submission_dir(self.root, self.submission_id) / f".tmp-run-{self.run}-{os.getpid()}-{secrets.token_hex(4)}"
        try:
            self.tmp.mkdir(parents=True)
        except OSError as exc:
            self._give_up(f"cannot create {self.tmp}: {exc}")

    def add(self, scene_id: int, view: int, arr: np.ndarray) -> None:
        """Append one view's rows (an array the validator passed)."""
        if self.given_up is not None:
            return
        try:
            if scene_id != self._scene:
                self._close_scene()
                if _scene_name(scene_id) in self._scenes:
                    return self._give_up(f"scene {scene_id} came back after another scene")
                self._scene, self._offset, self._index = int(scene_id), 0, []
                self._fh = open(self.tmp / f"{_scene_name(scene_id)}.rows", "wb")
            rows = _stored(arr)
            nbytes = rows.nbytes
            if self.bytes + nbytes > self.max_bytes:
                return self._give_up(f"the rows would exceed {self.max_bytes} bytes (the archive's size)")
            if nbytes:
                self._fh.write(rows.data)
            self._index.append((int(view), self._offset, rows.shape[0], rows.dtype.itemsize,
                                zlib.crc32(rows.data) if nbytes else 0))
            self._offset += nbytes
            self.bytes += nbytes
        except Exception as exc:  # noqa: BLE001 -- disk full, a folder swept away...: never fails validation
            self._give_up(f"write failed: {type(exc).__name__}: {exc}")

    def _close_scene(self) -> None:
        if self._fh is None:
            return
        self._fh.close()
        self._fh = None
        name = _scene_name(self._scene)
        index = np.array(self._index, dtype=INDEX_DTYPE)
        np.save(self.tmp / f"{name}.idx.npy", index, allow_pickle=False)
        self._scenes[name] = {"views": len(index), "bytes": self._offset,
                              "index_crc": zlib.crc32((self.tmp / f"{name}.idx.npy").read_bytes())}

    def commit(self) -> Path | None:
        """Finish the store: manifest last, then the folder renamed to ``run-<run>`` (a store
        there from before is replaced). Returns the folder, or None when the store was given up."""
        if self.given_up is not None:
            return None
        try:
            self._close_scene()
            manifest = {"format": FORMAT, "submission_id": self.submission_id, "run": self.run,
                        "archive": self.identity, "columns": P.MIN_COLUMNS, "bytes": self.bytes,
                        "scenes": self._scenes, "written_at": time.time()}
            (self.tmp / MANIFEST).write_text(json.dumps(manifest))
            final = run_dir(self.root, self.submission_id, self.run)
            if final.exists():
                _remove(final)
            os.rename(self.tmp, final)
        except Exception as exc:  # noqa: BLE001 -- the run is then scored from the archive
            self._give_up(f"commit failed: {type(exc).__name__}: {exc}")
            return None
        log.info("submission %s run %s: view store of %d scene(s), %.1f MB", self.submission_id, self.run,
                 len(self._scenes), self.bytes / 1e6)
        return final

    def abort(self) -> None:
        """Leave no store (validation failed or was interrupted)."""
        self._close_quietly()
        _remove(self.tmp)

    def _close_quietly(self) -> None:
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError:
                pass
            self._fh = None

    def _give_up(self, why: str) -> None:
        self.given_up = why
        log.warning("submission %s run %s: no view store (%s); the scorer reads the archive", self.submission_id,
                    self.run, why)
        self.abort()


@dataclass
class SceneViews:
    """Read access to one scene of a valid store: :meth:`load` a view's (N, 7) rows."""

    path: Path
    index: dict[int, tuple[int, int, int, int]]  # view -> (offset, rows, itemsize, crc)
    _fd: int = -1

    def __enter__(self) -> SceneViews:
        self._fd = os.open(self.path, os.O_RDONLY)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def load(self, view: int) -> np.ndarray:
        """The view's rows as stored (read-only array; its dtype is the submitted float type)."""
        try:
            offset, rows, itemsize, crc = self.index[view]
        except KeyError:
            raise StoreCorrupt(f"{self.path.name}: no view {view}") from None
        dtype = _STORED_FLOATS.get(itemsize)
        if dtype is None:
            raise StoreCorrupt(f"{self.path.name}: view {view} has item size {itemsize}")
        if rows == 0:
            return np.empty((0, P.MIN_COLUMNS), dtype=dtype)
        nbytes = rows * P.MIN_COLUMNS * itemsize
        data = os.pread(self._fd, nbytes, offset)
        if len(data) != nbytes or zlib.crc32(data) != crc:
            raise StoreCorrupt(f"{self.path.name}: view {view} does not match its checksum")
        return np.frombuffer(data, dtype=dtype).reshape(rows, P.MIN_COLUMNS)


def open_scene(root: Path, submission_id: int, run: int, archive: Path, scene_id: int) -> SceneViews | None:
    """The scene's views from a VALID store of this run and archive, else None (see the module doc)."""
    folder = run_dir(root, submission_id, run)
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
        if (manifest.get("format") != FORMAT or manifest.get("submission_id") != int(submission_id)
                or manifest.get("run") != int(run) or manifest.get("columns") != P.MIN_COLUMNS
                or manifest.get("archive") != _archive_identity(archive)):
            return None
        name = _scene_name(scene_id)
        entry = manifest["scenes"].get(name)
        if entry is None:
            return None
        raw = (folder / f"{name}.idx.npy").read_bytes()
        rows_path = folder / f"{name}.rows"
        if zlib.crc32(raw) != entry["index_crc"] or rows_path.stat().st_size != entry["bytes"]:
            return None
        from io import BytesIO

        index = np.load(BytesIO(raw), allow_pickle=False)
        if index.dtype != INDEX_DTYPE or len(index) != entry["views"]:
            return None
        return SceneViews(rows_path, {int(r["view"]): (int(r["offset"]), int(r["rows"]), int(r["itemsize"]),
                                                       int(r["crc"])) for r in index})
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _remove(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)


def remove(root: Path, submission_id: int, run: int | None = None) -> None:
    """Delete the stores of a submission (every run and temporary folder, or only ``run``'s complete one)."""
    if run is None:
        _remove(submission_dir(root, submission_id))
    else:
        folder = run_dir(root, submission_id, run)
        trash = folder.with_name(f".trash-run-{int(run)}-{secrets.token_hex(4)}")
        try:  # out of the way at once (a delete killed half-way leaves no run-<run> folder)
            os.rename(folder, trash)
        except OSError:
            trash = folder
        _remove(trash)
        try:
            submission_dir(root, submission_id).rmdir()  # only when nothing else is left
        except OSError:
            pass


def _entry_run(name: str) -> int | None:
    """The run of a store folder name (``run-N`` or ``.tmp-run-N-...``), else None."""
    if name.startswith("run-"):
        tail = name[4:]
    elif name.startswith(".tmp-run-"):
        tail = name[9:].split("-", 1)[0]
    else:
        return None
    return int(tail) if tail.isdigit() else None


def sweep(root: Path, live_runs: Callable[[Iterable[int]], dict[int, int]], *, now: float | None = None,
          max_age: float = ORPHAN_AGE_S, grace: float = SWEEP_GRACE_S) -> list[Path]:
    """Remove orphan stores: of submissions that no longer exist, of runs that are not their
    submission's live run, older than ``max_age`` s, or not a store at all; folders changed less
    than ``grace`` s ago are left for the next sweep. ``live_runs(ids)`` maps each submission id
    that exists and is not terminal to its current run. Returns what was removed."""
    if not root.is_dir():
        return []
    now = time.time() if now is None else now
    subs: dict[int, Path] = {}
    removed: list[Path] = []
    for p in root.iterdir():
        if p.is_dir() and p.name.isdigit():
            subs[int(p.name)] = p
        elif now - _mtime(p) >= grace:
            _remove(p) if p.is_dir() else p.unlink(missing_ok=True)
            removed.append(p)
    live = live_runs(list(subs)) if subs else {}
    for sid, folder in subs.items():
        for entry in list(folder.iterdir()):
            age = now - _mtime(entry)
            if age < grace:
                continue
            run = _entry_run(entry.name)
            if run is None or run != live.get(sid) or age >= max_age or not entry.is_dir():
                _remove(entry) if entry.is_dir() else entry.unlink(missing_ok=True)
                removed.append(entry)
        try:
            folder.rmdir()  # only when empty
        except OSError:
            pass
    return removed


def _mtime(p: Path) -> float:
    try:
        return p.lstat().st_mtime
    except OSError:
        return 0.0
