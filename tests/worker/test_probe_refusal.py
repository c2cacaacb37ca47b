"""A mostly empty submission (one probe row per scene, every other view empty) is refused by the
worker's validation step on a benchmark with hidden scenes, with a reason naming the problem;
the same archive is scored on a benchmark at level ``full`` (nothing hidden to probe). In-process
pipeline steps on the real tiny dataset and a real SQLite database."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from server.db import session_scope
from server.models import Benchmark
from tests.worker import helpers
from worker import pipeline


def probe_archive(tiny_submission: Path, dest: Path) -> Path:
    """The tiny baseline submission with every view emptied but view 0 of each scene, cut to one row."""
    with zipfile.ZipFile(dest, "w") as zf:
        for path in sorted(tiny_submission.rglob("*.npz")):
            rel = path.relative_to(tiny_submission).as_posix()
            rows = np.load(path)["arr_0"]
            keep = rows[:1] if path.stem == "0000" else rows[:0]
            buf = io.BytesIO()
            np.savez(buf, arr_0=keep)
            zf.writestr(rel, buf.getvalue())
    return dest


@pytest.mark.parametrize("level", ["per_scene", "none", "full"])
def test_mostly_empty_submissions_are_refused_where_scenes_are_hidden(service_factory, sqlite_url: str,  # type: ignore[no-untyped-def]
                                                                      tiny_submission: Path, tmp_path: Path,
                                                                      level: str) -> None:
    svc = service_factory(sqlite_url, "memory://")
    with session_scope(svc.settings) as s:
        s.get(Benchmark, svc.benchmark_id).detail_level = level
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, probe_archive(tiny_submission, tmp_path / "p.zip"))
    if level == "full":
        assert pipeline.prepare(svc.settings, sid, 1).scenes  # validated and queued for scoring
        assert helpers.state(svc.settings, sid)["status"] == "queued"
        return
    with pytest.raises(pipeline.SubmissionFailed) as failed:
        pipeline.prepare(svc.settings, sid, 1)
    st = helpers.state(svc.settings, sid)
    assert st["status"] == "failed" and st["reason"] == str(failed.value)
    assert "refused: only" in st["reason"] and "expected views" in st["reason"]
    assert "at least 50 %" in st["reason"]
    assert st["validation_report"]["ok"] is True  # the files are valid: the refusal is the probe's
