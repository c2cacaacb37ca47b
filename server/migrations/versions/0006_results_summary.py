"""Data migration: every finished submission's ``summary`` in the :class:`evaluator.results.Results`
list layout (:meth:`~evaluator.results.Results.brief`), rebuilt from its stored ``split_results``.

Before the one results model, the worker stored ``summary = {"overall", "per_split"}``; the server
now serves such a summary as ``null`` (no AP in "My submissions" until a rerun). The upgrade rebuilds
the summary of each finished submission whose summary is missing or in the old layout from the
current run's ``split_results`` rows (the same rows the API's ``results`` is read from), in batches
of :data:`BATCH` submissions; a summary already in the new layout is left as it is, so running it
again changes nothing. A finished submission without split rows keeps its summary.

The downgrade is the inverse: each summary in the new layout becomes ``{"overall", "per_split"}``
again (metrics only, as the old worker wrote it), so the code before 0006 shows the AP.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16 05:10:00
"""
from __future__ import annotations

from typing import Any

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

#: submissions read and written per round trip
BATCH = 500

_submissions = sa.table(
    "submissions",
    sa.column("id", sa.Integer), sa.column("status", sa.String), sa.column("run", sa.Integer),
    sa.column("benchmark_id", sa.Integer), sa.column("camera", sa.String), sa.column("summary", sa.JSON),
    sa.column("evaluator_version", sa.String), sa.column("protocol_id", sa.String), sa.column("gt_sha256", sa.String),
)
_split_results = sa.table(
    "split_results",
    sa.column("id", sa.Integer), sa.column("submission_id", sa.Integer), sa.column("run", sa.Integer),
    sa.column("split", sa.String), sa.column("evaluator_version", sa.String), sa.column("metrics", sa.JSON),
    sa.column("ci", sa.JSON), sa.column("failures", sa.JSON), sa.column("n_scenes", sa.Integer),
)
_benchmarks = sa.table("benchmarks", sa.column("id", sa.Integer), sa.column("name", sa.String))


def _is_new_layout(summary: Any) -> bool:
    return isinstance(summary, dict) and isinstance(summary.get("splits"), dict)


def _batches(conn: sa.Connection) -> Any:
    """Finished submissions (id, run, benchmark name, camera, summary, versions), by id, in batches."""
    last = 0
    while True:
        rows = conn.execute(
            sa.select(_submissions.c.id, _submissions.c.run, _benchmarks.c.name, _submissions.c.camera,
                      _submissions.c.summary, _submissions.c.evaluator_version, _submissions.c.protocol_id,
                      _submissions.c.gt_sha256)
            .join(_benchmarks, _benchmarks.c.id == _submissions.c.benchmark_id)
            .where(_submissions.c.status == "finished", _submissions.c.id > last)
            .order_by(_submissions.c.id).limit(BATCH)
        ).all()
        if not rows:
            return
        yield rows
        last = rows[-1].id


def _rebuilt(sub: Any, split_rows: list[Any]) -> dict[str, Any]:
    from evaluator.protocol import PROTOCOL_ID
    from evaluator.results import Results, SplitResults, split_order

    by_split = {r.split: r for r in split_rows}
    splits = {name: SplitResults(metrics=r.metrics, ci=r.ci, failures=r.failures or {}, n_scenes=r.n_scenes)
              for name in split_order(list(by_split)) for r in [by_split[name]]}
    version = next((r.evaluator_version for r in split_rows), None) or sub.evaluator_version
    return Results(protocol_id=sub.protocol_id or PROTOCOL_ID, evaluator_version=version, benchmark=sub.name,
                   camera=sub.camera, gt_sha256=sub.gt_sha256, run=sub.run, splits=splits).brief()


def upgrade() -> None:
    conn = op.get_bind()
    for rows in _batches(conn):
        todo = {r.id: r for r in rows if not _is_new_layout(r.summary)}
        if not todo:
            continue
        found: dict[int, list[Any]] = {}
        for sr in conn.execute(
                sa.select(_split_results).where(_split_results.c.submission_id.in_(list(todo)))
                .order_by(_split_results.c.id)):
            if sr.run == todo[sr.submission_id].run:
                found.setdefault(sr.submission_id, []).append(sr)
        for sub_id, split_rows in found.items():
            conn.execute(_submissions.update().where(_submissions.c.id == sub_id)
                         .values(summary=_rebuilt(todo[sub_id], split_rows)))


def downgrade() -> None:
    from evaluator.results import ALL_SPLIT

    conn = op.get_bind()
    for rows in _batches(conn):
        for r in rows:
            if not _is_new_layout(r.summary):
                continue
            splits = r.summary["splits"]
            old = {"overall": dict((splits.get(ALL_SPLIT) or {}).get("metrics") or {}),
                   "per_split": {k: dict(v.get("metrics") or {}) for k, v in splits.items() if k != ALL_SPLIT}}
            conn.execute(_submissions.update().where(_submissions.c.id == r.id).values(summary=old))
