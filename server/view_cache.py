"""The 3-D view's outcome cache: the contract between the worker, which scores one view
(``worker/view3d.py``, task ``server.queue.VIEW_TASK``), and the web endpoint, which only reads
(``web/routes.py``). Both depend on this module; neither imports the other.

One JSON file per :class:`OutcomeKey` under ``<data_dir>/view3d``:
``{"version", "n_rows", "rows": [[7 floats]], "scored": None | {"rows", "seal", "wrench",
"collision", "outcome"}, "note"}`` — rows in the view's camera frame, metres; ``outcome`` one of
``evaluator.protocol.OUTCOMES`` per scored row (computed by the worker with the evaluator's rule).
Non-finite numbers are stored as null.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluator.jsonsafe import nan_for_null
from server.settings import Settings

#: bump when the cached JSON changes shape (2: the worker stores each row's ``outcome``)
CACHE_VERSION = 2
#: seconds before a missing cache entry may be requested from the worker again
PENDING_RETRY_S = 60.0


def view_cache_dir(settings: Settings) -> Path:
    """``<data_dir>/view3d`` (the worker writes, the web endpoint reads)."""
    return Path(settings.data_dir) / "view3d"


@dataclass(frozen=True)
class OutcomeKey:
    """Identifies one cached outcome computation: a submission run's view, or the baseline's (``submission_id=None``)."""

    benchmark: str
    scene_id: int
    camera: str
    view: int
    submission_id: int | None = None
    run: int = 0
    #: the admin a hidden scene is scored for (None: the public view); the worker checks this user
    #: is an admin itself, and an admin's entry is kept apart from the public one
    requester: int | None = None

    def file_name(self) -> str:
        who = "baseline" if self.submission_id is None else f"s{self.submission_id}-r{self.run}"
        if self.requester is not None:
            who += f"-u{self.requester}"
        safe_bench = "".join(c if c.isalnum() or c in "-_." else "_" for c in self.benchmark)[:64]
        return f"v{CACHE_VERSION}-{safe_bench}-{who}-{self.scene_id}-{self.camera}-{self.view}.json"

    def to_dict(self) -> dict[str, Any]:
        return {"benchmark": self.benchmark, "scene_id": self.scene_id, "camera": self.camera, "view": self.view,
                "submission_id": self.submission_id, "run": self.run, "requester": self.requester}

    @classmethod
    def from_dict(cls, key: dict[str, Any]) -> OutcomeKey:
        """The key sent to the worker (:meth:`to_dict`), with its types checked."""
        sid, who = key.get("submission_id"), key.get("requester")
        return cls(str(key["benchmark"]), int(key["scene_id"]), str(key["camera"]), int(key["view"]),
                   None if sid is None else int(sid), int(key.get("run") or 0), None if who is None else int(who))


def note_entry(text: str) -> dict[str, Any]:
    """A cache entry without outcomes, saying why (at most 500 characters)."""
    return {"version": CACHE_VERSION, "n_rows": 0, "rows": [], "scored": None, "note": text[:500]}


def scored_from_cache(entry: dict[str, Any]) -> dict[str, np.ndarray] | None:
    """The scored rows of an entry as arrays: ``rows`` (K, 7) float64, ``seal``/``wrench`` (K,)
    float64 (NaN for null), ``collision`` (K,) bool, ``outcome`` (K,) str; None without outcomes."""
    sc = entry.get("scored")
    if not sc:
        return None
    return {
        "rows": np.asarray(sc["rows"], dtype=np.float64).reshape(-1, 7),
        "seal": np.asarray(nan_for_null(list(sc["seal"])), dtype=np.float64),
        "wrench": np.asarray(nan_for_null(list(sc["wrench"])), dtype=np.float64),
        "collision": np.asarray(sc["collision"], dtype=bool),
        "outcome": np.asarray([str(x) for x in sc["outcome"]], dtype=object),
    }


def write_cached(cache_dir: Path, key: OutcomeKey, entry: dict[str, Any]) -> Path:
    """Store ``entry`` atomically (temp file + rename) and clear the pending marker."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    final = cache_dir / key.file_name()
    tmp = cache_dir / f".{uuid.uuid4().hex}.tmp"
    tmp.write_text(json.dumps(entry, allow_nan=False))
    os.replace(tmp, final)
    (cache_dir / (key.file_name() + ".pending")).unlink(missing_ok=True)
    return final


def read_cached(cache_dir: Path, key: OutcomeKey) -> dict[str, Any] | None:
    """The cached entry of ``key``, or None (missing, unreadable or of another version)."""
    try:
        entry = json.loads((cache_dir / key.file_name()).read_text())
    except (OSError, ValueError):
        return None
    return entry if isinstance(entry, dict) and entry.get("version") == CACHE_VERSION else None


def claim_pending(cache_dir: Path, key: OutcomeKey, now: float | None = None) -> bool:
    """True if the caller should ask the worker for ``key`` (no request in the last :data:`PENDING_RETRY_S`)."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    marker = cache_dir / (key.file_name() + ".pending")
    now = time.time() if now is None else now
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        os.close(fd)
        return True
    except FileExistsError:
        try:
            if now - marker.stat().st_mtime > PENDING_RETRY_S:
                os.utime(marker, (now, now))
                return True
        except OSError:
            return True
        return False
