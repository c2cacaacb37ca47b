"""Launch ``suctionboard worker`` with faults injected, for the fault tests (never used in production).

``SB_FAULTS`` is a comma-separated list of ``kind:target[:arg]``; each fault fires ONCE across
all worker processes and restarts (a marker file in ``SB_FAULT_DIR`` records that it fired):

- ``fail:upsert_scene_result`` — the first scene-result write raises ``sqlalchemy.exc.OperationalError``
  (a transient database error: the task must be retried and the submission complete);
- ``hang:finish:SECONDS`` — the first aggregation sleeps (a window to SIGKILL the worker in);
- ``hang:validate:SECONDS`` — the first validation sleeps;
- ``hang:score:SECONDS`` — the first scene scoring sleeps after the ground truth is loaded;
- ``crash:score:SCENE`` — EVERY scoring of scene ``SCENE`` kills its process (``os._exit``, as a
  segfault or the OOM killer would): a poison task.
- ``crash:validate:WORD`` — EVERY validation of an archive whose file name contains ``WORD`` kills
  its process (the validation OOM loop).

The patches are applied before Celery forks its pool, so every pool process inherits them.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO_ROOT))


def _first_time(name: str) -> bool:
    """True exactly once per fault name (atomic marker file)."""
    marker = Path(os.environ["SB_FAULT_DIR"]) / f"{name}.fired"
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.write(fd, f"{os.getpid()} {time.time()}\n".encode())
    os.close(fd)
    return True


def _install(spec: str) -> None:
    from sqlalchemy.exc import OperationalError

    from worker import pipeline, results

    kind, target, *rest = spec.split(":")
    name = f"{kind}-{target}"
    if kind == "fail" and target == "upsert_scene_result":
        original = results.upsert_scene_result

        def failing(*args, **kwargs):  # type: ignore[no-untyped-def]
            if _first_time(name):
                raise OperationalError("INSERT INTO scene_results ...", {}, Exception("injected: database is locked"))
            return original(*args, **kwargs)

        results.upsert_scene_result = failing
        return
    if kind == "hang":
        seconds = float(rest[0]) if rest else 60.0
        # each hangs INSIDE its step's attempt (after the lease is taken)
        attr = {"finish": "_aggregate", "validate": "_run_validator", "score": "_score_scene"}[target]
        original = getattr(pipeline, attr)

        def hanging(*args, **kwargs):  # type: ignore[no-untyped-def]
            if _first_time(name):
                Path(os.environ["SB_FAULT_DIR"], f"{name}.hanging").write_text(str(os.getpid()))
                time.sleep(seconds)
            return original(*args, **kwargs)

        setattr(pipeline, attr, hanging)
        return
    if kind == "crash" and target == "score":
        scene = int(rest[0])
        original = pipeline._score_scene

        def crashing(settings, job, scene_id):  # type: ignore[no-untyped-def]
            if scene_id == scene:
                Path(os.environ["SB_FAULT_DIR"], f"{name}.{time.time_ns()}.crashed").write_text(str(os.getpid()))
                os._exit(70)
            return original(settings, job, scene_id)

        pipeline._score_scene = crashing
        return
    if kind == "crash" and target == "validate":
        word = rest[0]
        original_validator = pipeline._run_validator

        def crashing_validator(settings, job):  # type: ignore[no-untyped-def]
            if word in job.archive.name:
                Path(os.environ["SB_FAULT_DIR"], f"{name}.{time.time_ns()}.crashed").write_text(str(os.getpid()))
                os._exit(137)
            return original_validator(settings, job)

        pipeline._run_validator = crashing_validator
        return
    raise SystemExit(f"unknown fault {spec!r}")


def main() -> int:
    for spec in filter(None, os.environ.get("SB_FAULTS", "").split(",")):
        _install(spec.strip())
    from suctionboard.cli import main as cli_main

    return cli_main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
