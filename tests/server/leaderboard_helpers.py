"""Finished submissions with chosen metrics for leaderboard tests (server and browser)."""

from __future__ import annotations

import datetime as dt

from evaluator.protocol import METRIC_NAMES
from server.models import Benchmark, SplitResult, Submission, User
from server.settings import Settings
from server.db import session_scope
from server.states import record_created
from tests.server.helpers import BENCH, fake_finish


def add(settings: Settings, who: str = "alice", method: str = "Net", ap: float = 50.0, ap08: float | None = 40.0,
        finished: bool = True, public: bool = True, hidden: bool = False,
        submitted_at: dt.datetime | None = None) -> int:
    """A submission of ``who`` on ``tiny``/realsense inserted directly (no upload). When finished,
    every split's metrics are all ``ap`` except ``AP_0.8`` = ``ap08`` (None: missing), each with
    the CI [0.9 v, 1.1 v]. Returns its id."""
    with session_scope(settings) as s:
        bench = s.query(Benchmark).filter_by(name=BENCH).one()
        owner = s.query(User).filter_by(name=who).one()
        sub = Submission(owner_id=owner.id, benchmark_id=bench.id, camera="realsense", splits=list(bench.splits),
                         method_name=method, sha256=f"{s.query(Submission).count():064x}", size_bytes=1,
                         progress_total=4, is_public=public, hidden=hidden,
                         submitted_at=submitted_at or dt.datetime.now(dt.UTC))
        s.add(sub)
        s.flush()
        record_created(s, sub)
        sid = sub.id
    if finished:
        fake_finish(settings, sid, ap)
        metrics = {name: ap for name in METRIC_NAMES}
        if ap08 is None:
            del metrics["AP_0.8"]
        else:
            metrics["AP_0.8"] = ap08
        with session_scope(settings) as s:
            for row in s.query(SplitResult).filter_by(submission_id=sid):
                row.metrics = metrics
                row.ci = {k: [0.9 * v, 1.1 * v] for k, v in metrics.items()}
    return sid
