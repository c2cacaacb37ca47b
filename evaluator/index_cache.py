"""On-disk cache of the per-object and per-scene data the scorer derives from a benchmark.

Building an object's data (voxelised model, dense cloud in voxel order, its CSR grid index, the
model clusters) costs a few hundred milliseconds and parsing a scene's 256 annotation files tens of
milliseconds; both are the same for every submission. They are built once per benchmark and stored
as flat arrays in one file per entry that every process maps read-only (one ``mmap`` per entry, the
arrays ``numpy.frombuffer`` views of it: no header to parse per array), so a scene loads in a few
milliseconds and several processes share one copy in the page cache.

Layout (``DIR`` = :func:`cache_dir`)::

    DIR/<kind>-<name>-<key>/data.bin   every array, flat, each at a 64-byte aligned offset
    DIR/<kind>-<name>-<key>/meta.json  format, key, each array's dtype, shape and offset, scalars

``key`` hashes the cache format, the constants the data depends on and the size and modification
time (ns) of every source file, so an edited source makes a new entry (and the stale one is
removed). An entry is written into a temporary folder and renamed into place in one step: a reader
sees a complete entry or none, and builders racing on one entry all succeed (the first rename wins;
the others discard their copy and map the winner's). ``meta.json`` is written last and lists every
array's dtype and shape; an entry that does not match it (truncated, foreign, corrupt header) is
removed and rebuilt. Any error writing the cache (read-only folder, full disk) falls back to the
data built in memory: the cache changes speed, never results.

Where: ``<dataset>/.index-cache`` when the dataset folder is writable, else a user cache folder
(``$XDG_CACHE_HOME/suctionboard/index/<hash of the dataset path>``, default ``~/.cache``). The
environment variable ``SUCTIONBOARD_INDEX_CACHE`` overrides it: ``off`` (or ``0``) disables the
cache, any other value is the folder to use.
"""

from __future__ import annotations

import hashlib
import json
import mmap
import os
import shutil
import uuid
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

#: bumped whenever what an entry holds or how it is built changes (old entries are then ignored)
FORMAT = 1
#: name of the cache folder inside a writable dataset folder
DIR_NAME = ".index-cache"
ENV = "SUCTIONBOARD_INDEX_CACHE"
_OFF = ("0", "off", "false", "no", "none")


class CacheError(RuntimeError):
    """An entry on disk does not match its ``meta.json`` (it is then rebuilt)."""


def _writable_dir(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


def cache_dir(dataset_root: str | Path, setting: str | Path | bool | None = None) -> Path | None:
    """The cache folder of a dataset, or ``None`` when caching is off or no folder is writable.

    ``setting``: ``False`` off; a path: that folder; ``None``/``True``: ``$SUCTIONBOARD_INDEX_CACHE``
    if set, else ``<dataset>/.index-cache`` when writable, else the user cache folder."""
    if setting is False:
        return None
    if setting is None or setting is True:
        env = os.environ.get(ENV, "").strip()
        if env.lower() in _OFF:
            return None
        setting = env or None
    if setting is not None:
        path = Path(setting)
        return path if _writable_dir(path) else None
    root = Path(dataset_root).resolve()
    local = root / DIR_NAME  # created by the first write, not here
    if os.access(local if local.is_dir() else root, os.W_OK | os.X_OK):
        return local
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    user = base / "suctionboard" / "index" / hashlib.sha256(str(root).encode()).hexdigest()[:16]
    return user if _writable_dir(user) else None


def source_key(files: Iterable[str | Path], *parts: object) -> str:
    """Hash of the cache format, ``parts`` (constants the data depends on) and each file's path
    name, size and modification time in ns (a missing file counts as absent, not as an error)."""
    h = hashlib.sha256(f"suctionboard-index-cache/{FORMAT}".encode())
    for p in parts:
        h.update(b"\0" + repr(p).encode())
    for f in files:
        name = os.path.basename(f)
        try:
            st = os.stat(f)
            h.update(f"\0{name}:{st.st_size}:{st.st_mtime_ns}".encode())
        except OSError:
            h.update(f"\0{name}:absent".encode())
    return h.hexdigest()[:32]


_ALIGN = 64


def _layout(arrays: dict[str, np.ndarray]) -> tuple[dict[str, list], int]:
    """Each array's ``[dtype, shape, offset]`` in ``data.bin`` and the file's size."""
    out, at = {}, 0
    for name, a in arrays.items():
        a = np.asarray(a)
        out[name] = [a.dtype.str, list(a.shape), at]
        at += -(-a.nbytes // _ALIGN) * _ALIGN
    return out, at


def _load_entry(path: Path, key: str) -> tuple[dict[str, np.ndarray], dict]:
    """Map every array of a complete entry (read-only views of one mapping); :class:`CacheError`
    if the entry does not match its ``meta.json``."""
    try:
        meta = json.loads((path / "meta.json").read_text())
    except (OSError, ValueError) as exc:
        raise CacheError(f"{path}: unreadable meta.json: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("key") != key or meta.get("format") != FORMAT:
        raise CacheError(f"{path}: meta.json is for another key or format")
    arrays: dict[str, np.ndarray] = {}
    try:
        size = int(meta["size"])
        with open(path / "data.bin", "rb") as f:
            if os.fstat(f.fileno()).st_size != size:
                raise CacheError(f"{path / 'data.bin'}: {os.fstat(f.fileno()).st_size} bytes, meta.json says {size}")
            buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        for name, (dtype, shape, offset) in meta["arrays"].items():
            dt = np.dtype(dtype)
            count = int(np.prod(shape, dtype=np.int64))
            if dt.hasobject or offset < 0 or offset + count * dt.itemsize > size:
                raise CacheError(f"{path}: array {name} lies outside data.bin")
            arrays[name] = np.frombuffer(buf, dtype=dt, count=count, offset=offset).reshape(shape)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CacheError(f"{path}: {exc}") from exc
    return arrays, meta.get("meta", {})


def _remove(path: Path) -> None:
    """Remove an entry folder: renamed aside first, so no reader finds it half-deleted."""
    trash = path.with_name(f".trash-{path.name}-{uuid.uuid4().hex[:8]}")
    try:
        os.rename(path, trash)
    except OSError:
        return
    shutil.rmtree(trash, ignore_errors=True)


def _write_entry(directory: Path, final: Path, key: str, arrays: dict[str, np.ndarray], meta: dict) -> bool:
    """Write an entry into a temporary folder and rename it to ``final``; ``False`` if another
    builder's rename won (its entry is kept). OSError on a failed write."""
    tmp = directory / f".tmp-{final.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    try:
        layout, size = _layout(arrays)
        with open(tmp / "data.bin", "wb") as f:
            for name, a in arrays.items():
                f.seek(layout[name][2])
                f.write(np.ascontiguousarray(a).tobytes())
            f.truncate(size)
        doc = {"format": FORMAT, "key": key, "meta": meta, "size": size, "arrays": layout}
        (tmp / "meta.json").write_text(json.dumps(doc))
        try:
            os.rename(tmp, final)
        except OSError:
            if final.is_dir():  # another builder renamed first
                return False
            raise
        return True
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def load_or_build(directory: Path | None, kind: str, name: str, key: str,
                  build: Callable[[], tuple[dict[str, np.ndarray], dict]]) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays (memory-mapped, read-only) and JSON ``meta`` of entry ``kind-name-key``, built
    with ``build()`` and stored first if absent, stale or corrupt. Without a ``directory``, or if
    the cache cannot be written, ``build()``'s own in-memory result is returned."""
    if directory is None:
        return build()
    final = directory / f"{kind}-{name}-{key}"
    built = None
    for _attempt in range(3):
        if final.is_dir():
            try:
                return _load_entry(final, key)
            except CacheError:
                _remove(final)
        if built is None:
            built = build()
        try:
            if _write_entry(directory, final, key, *built):
                _drop_stale(directory, kind, name, final.name)
        except OSError:
            return built
    return built if built is not None else build()


def _drop_stale(directory: Path, kind: str, name: str, keep: str) -> None:
    """Remove the other entries of ``kind-name`` (older keys)."""
    prefix = f"{kind}-{name}-"
    try:
        entries = [p for p in directory.iterdir() if p.name.startswith(prefix) and p.name != keep]
    except OSError:
        return
    for p in entries:
        _remove(p)


def prebuild(dataset_root: str | Path, setting: str | Path | bool | None = None) -> dict:
    """Build every entry of a benchmark now (each object of its test scenes, each test scene's
    poses for each camera) instead of on first use; returns counts, the folder and the seconds.
    A scene that cannot be read is counted in ``unreadable`` (its scoring will report it)."""
    import time

    from .dataset import Dataset, DatasetError

    t0 = time.perf_counter()
    ds = Dataset(dataset_root, index_cache=setting, cache_bytes=0)  # keep nothing in memory
    if ds.index_cache_dir is None:
        return {"dir": None, "objects": 0, "scenes": 0, "unreadable": 0, "seconds": 0.0}
    objects: set[int] = set()
    scenes = unreadable = 0
    for scene in ds.manifest.test_scenes():
        for camera in ds.manifest.cameras:
            if ds.scene_path(scene, camera).is_dir():
                try:
                    objects.update(ds.load_scene(scene, camera).obj_ids)
                except DatasetError:
                    unreadable += 1
                    continue
                scenes += 1
    return {"dir": str(ds.index_cache_dir), "objects": len(objects), "scenes": scenes, "unreadable": unreadable,
            "seconds": round(time.perf_counter() - t0, 2)}
