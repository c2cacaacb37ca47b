"""Progress of the one-command demo's background set-up (``suctionboard up``), as a small JSON file.

``suctionboard up`` starts the server at once and prepares the demo in a background process
(:mod:`suctionboard.seeding`): generate the synthetic benchmark if missing, register it, compute
and upload the baseline entries, wait for their evaluations. That process writes its progress to
``<data_dir>/setup-status.json``; ``GET /api/v1/setup`` serves it and every page shows it as a
banner while it runs. A deployment that never ran ``up`` has no file: stage ``"none"``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

FILE_NAME = "setup-status.json"
#: stages in order; "done" and "failed" are final
STAGES = ("generating", "registering", "baselines", "evaluating", "done", "failed")
_FIELDS = ("stage", "message", "done", "total", "benchmark", "updated_at")


def status_path(data_dir: str | Path) -> Path:
    return Path(data_dir) / FILE_NAME


def write_status(data_dir: str | Path, stage: str, message: str, done: int = 0, total: int = 0,
                 benchmark: str | None = None) -> None:
    """Replace the status atomically (write a temporary file, then rename it over the old one)."""
    if stage not in STAGES:
        raise ValueError(f"unknown set-up stage {stage!r}")
    path = status_path(data_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"stage": stage, "message": message, "done": int(done), "total": int(total),
                               "benchmark": benchmark, "updated_at": time.time()}))
    os.replace(tmp, path)


def read_status(data_dir: str | Path) -> dict[str, Any]:
    """The current status (only the known fields, never more than a small file's worth)."""
    path = status_path(data_dir)
    try:
        with open(path, "rb") as f:
            raw = json.loads(f.read(4096))
    except (OSError, ValueError):
        return {"stage": "none", "message": "", "done": 0, "total": 0, "benchmark": None, "updated_at": None}
    out = {k: raw.get(k) for k in _FIELDS}
    if out["stage"] not in STAGES:
        out["stage"] = "none"
    return out
