"""Leaderboards: one row per method, one fixed submission per row (:data:`RULE`), JSON or CSV, cached.

A method is (owner, method name case-insensitively). Its row is the submission its owner pinned
(``server/pins.py``), else its best AP on ``all``; the sort column only orders and ranks the rows
(standard competition ranking). Each row carries, for every result split
("all" = the overall test AP, then each test split), the paper metrics with their bootstrap CI.
Rendered bodies are cached per (benchmark, camera, split, sort, order, format): served without
any query for ``ttl_seconds``, then re-validated against a cheap stamp of the board's
submissions (count, max id, max updated_at), so results written by the worker process show up
within the TTL; changes made through the API clear the cache at once.
"""

from __future__ import annotations

import csv
import datetime as dt
import gzip
import hashlib
import io
import json
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from cachetools import LRUCache
from sqlalchemy import ColumnElement, and_, func, select
from sqlalchemy.orm import Session

from evaluator.jsonsafe import finite_or_none
from evaluator.protocol import METRIC_NAMES, PAPER_METRICS
from evaluator.results import ALL_SPLIT
from server import holdout, pins
from server.disclosure import Policy, metric_cell
from server.models import RESULT_SPLITS, Benchmark, SplitResult, Submission, User
from server.settings import Settings

SORT_FIELDS: tuple[str, ...] = (*METRIC_NAMES, "submitted_at", "method_name")
#: columns of every split in a row
COLUMNS: tuple[str, ...] = PAPER_METRICS
GZIP_MIN_BYTES = 1024


@dataclass(frozen=True)
class Query:
    benchmark: str
    camera: str
    split: str = "all"
    sort: str = "AP"
    order: str = "desc"
    format: str = "json"


@dataclass
class Rendered:
    body: bytes
    media_type: str
    etag: str
    gzip_body: bytes | None = None  # compressed once, served to clients sending Accept-Encoding: gzip


#: the rule of a board, in one sentence (the page and the JSON state it)
RULE = ("Each method (an owner's method name, case-insensitive) shows one fixed submission: the one its owner "
        "pinned, otherwise its best AP on all test scenes (the earlier submission on a tie); sorting only reorders "
        "these rows, equal values share a rank (1, 2, 2, 4) and rows without a value come last.")


def _eligible(benchmark: Benchmark, camera: str) -> ColumnElement[bool]:
    """Where-clause of the submissions a board may show: finished, public, not hidden."""
    return and_(Submission.benchmark_id == benchmark.id, Submission.camera == camera, Submission.status == "finished",
                Submission.is_public.is_(True), Submission.hidden.is_(False))


#: one eligible submission as :func:`pick_shown` reads it: (id, owner id, method name, submitted
#: at, pinned at or None, its metrics on split ``all`` or None)
Candidate = tuple[int, int, str, dt.datetime, dt.datetime | None, Mapping[str, Any] | None]


def pick_shown(candidates: Iterable[Candidate]) -> dict[int, bool]:
    """The submission each method shows, independent of any sort: ``{submission id: shown because pinned}``.

    A method (:func:`server.pins.method_key`) shows its pinned submission (the most recently pinned
    one if a rename brought two pins together), else its best ``AP`` on split ``all``; on equal AP
    the earlier submission (``submitted_at``, then lower id) wins, and a submission without a
    finite AP loses to any with one. Pure: the server (:func:`choose_shown`) and the web tests'
    fake API use it.
    """
    best: dict[tuple[int, str], tuple[tuple[Any, ...], int, bool]] = {}
    for sid, owner_id, method, submitted, pinned_at, metrics in candidates:
        ap = finite_or_none((metrics or {}).get("AP"))
        if pinned_at is not None:  # any pin beats every unpinned one; the latest pin wins
            preference: tuple[Any, ...] = (1, pinned_at.timestamp(), sid)
        else:  # higher AP, then earlier submission
            preference = (0, float("-inf") if ap is None else ap, -submitted.timestamp(), -sid)
        key = pins.method_key(owner_id, method)
        cur = best.get(key)
        if cur is None or preference > cur[0]:
            best[key] = (preference, sid, pinned_at is not None)
    return {sid: pinned for _, sid, pinned in best.values()}


def choose_shown(session: Session, benchmark: Benchmark, camera: str) -> dict[int, bool]:
    """:func:`pick_shown` over the board's eligible submissions (finished, public, not hidden)."""
    q = (
        select(Submission.id, Submission.owner_id, Submission.method_name, Submission.submitted_at,
               Submission.pinned_at, SplitResult.metrics)
        .outerjoin(SplitResult, and_(SplitResult.submission_id == Submission.id, SplitResult.run == Submission.run,
                                     SplitResult.split == ALL_SPLIT))
        .where(_eligible(benchmark, camera))
    )
    return pick_shown(tuple(row) for row in session.execute(q))  # type: ignore[misc]


def _sort_value(row: dict[str, Any], sort: str, split: str) -> Any:
    """The value ``row`` is sorted and ranked by (None: no value, sorts last)."""
    if sort == "submitted_at":
        return row["submitted_at"]
    if sort == "method_name":
        return row["method_name"].strip().lower()
    return finite_or_none(row["_raw"].get(split, {}).get(sort))


def order_and_rank(rows: list[dict[str, Any]], sort: str, split: str, order: str) -> list[dict[str, Any]]:
    """``rows`` ordered by ``sort`` on ``split`` with standard competition ranks (1, 2, 2, 4).

    Rows with equal values share a rank and are listed by method name, then submission id; rows
    without a value (null, non-finite) come last in either order and share the last rank.
    """
    valued = [r for r in rows if _sort_value(r, sort, split) is not None]
    missing = [r for r in rows if _sort_value(r, sort, split) is None]
    tie_break = lambda r: (r["method_name"].strip().lower(), r["submission_id"])  # noqa: E731 -- a named one-line key/helper reads better than a def here
    valued.sort(key=tie_break)
    valued.sort(key=lambda r: _sort_value(r, sort, split), reverse=(order == "desc"))  # stable: ties keep tie_break
    missing.sort(key=tie_break)
    out: list[dict[str, Any]] = []
    previous: Any = object()
    rank = 0
    for position, row in enumerate(valued, start=1):
        value = _sort_value(row, sort, split)
        if value != previous:
            rank, previous = position, value
        out.append({"rank": rank, **row})
    out += [{"rank": len(valued) + 1, **row} for row in missing]
    return out


def build_rows(session: Session, benchmark: Benchmark, camera: str, split: str, sort: str, order: str,
               policy: Policy | None = None) -> list[dict[str, Any]]:
    """Leaderboard rows (dicts, ranked) for ``benchmark``/``camera``, the rule of :data:`RULE`.

    Which submission a method shows is chosen once (:func:`choose_shown`), whatever ``sort``,
    ``split`` and ``order`` are; those only order and rank the rows (:func:`order_and_rank`, on
    the stored values). The cells show what the benchmark's detail level shows to everybody
    (``policy``, :mod:`server.disclosure`: rounded values, intervals withheld for few scenes).
    """
    policy = policy or Policy.of(benchmark.detail_level, None, None)
    options = holdout.options_of(session, benchmark)
    if options is not None and (options.ladder or options.private_split):
        return holdout_rows(session, benchmark, camera, split, sort, order, policy, options)
    shown = choose_shown(session, benchmark, camera)
    if not shown:
        return []
    q = (
        select(Submission.id, User.name, Submission.method_name, Submission.paper_url, Submission.code_url,
               Submission.is_baseline, Submission.submitted_at, Submission.evaluator_version,
               SplitResult.split, SplitResult.metrics, SplitResult.ci, SplitResult.n_scenes)
        .join(User, User.id == Submission.owner_id)
        .outerjoin(SplitResult, and_(SplitResult.submission_id == Submission.id, SplitResult.run == Submission.run))
        .where(Submission.id.in_(list(shown)), _eligible(benchmark, camera))  # still eligible (no race)
    )
    subs: dict[int, dict[str, Any]] = {}
    for (sid, owner, method, paper, code, baseline, submitted, ev, sp, metrics, ci, n_scenes) in session.execute(q):
        row = subs.get(sid)
        if row is None:
            row = subs[sid] = {
                "submission_id": sid, "method_name": method, "owner": owner, "paper_url": paper, "code_url": code,
                "is_baseline": bool(baseline), "pinned": shown[sid],
                "submitted_at": submitted.strftime("%Y-%m-%dT%H:%M:%SZ"), "evaluator_version": ev, "splits": {},
                "_raw": {},
            }
        if sp is not None:
            row["_raw"][sp] = metrics or {}
            row["splits"][sp] = {name: metric_cell(metrics or {}, ci, n_scenes, name, policy) for name in COLUMNS}
    ranked = order_and_rank(list(subs.values()), sort, split, order)
    for row in ranked:
        row.pop("_raw")
    return ranked


def holdout_rows(session: Session, benchmark: Benchmark, camera: str, split: str, sort: str, order: str,
                 policy: Policy, options: Any, part: str = "public") -> list[dict[str, Any]]:
    """The board of a benchmark with hidden-set options on (``server/holdout.py``): values on the
    public part (``part="private"``: on the private part, for admins or once revealed; the same
    rows, chosen on the public part); under the Ladder each method's row is the submission that
    last moved its ladder, showing only its ladder AP on all scenes (pins do not apply)."""
    private = holdout.private_scenes(benchmark, options, policy.private_fraction)
    q = (select(Submission.id, Submission.owner_id, Submission.method_name, Submission.submitted_at,
                Submission.pinned_at, User.name, Submission.paper_url, Submission.code_url, Submission.is_baseline,
                Submission.evaluator_version)
         .join(User, User.id == Submission.owner_id).where(_eligible(benchmark, camera))
         .order_by(Submission.submitted_at, Submission.id))
    subs = {row[0]: row for row in session.execute(q)}
    scores = holdout.scores_of(session, list(subs), private)  # the public part (all scenes if none private)
    if options.ladder:
        by_method: dict[tuple[int, str], list[int]] = {}
        for sid, row in subs.items():
            by_method.setdefault(pins.method_key(row[1], row[2]), []).append(sid)
        shown: dict[int, float | None] = {}
        for sids in by_method.values():
            steps = holdout.ladder(((sid, scores[sid].get(ALL_SPLIT, {}).get("metrics", {}).get("AP")) for sid in sids),
                                   policy.ladder_margin)
            best = steps[sids[-1]]
            if best is not None:
                shown[best[0]] = best[1]
        chosen = {sid: False for sid in shown}
    else:
        chosen = pick_shown((sid, r[1], r[2], r[3], r[4], scores[sid].get(ALL_SPLIT, {}).get("metrics"))
                            for sid, r in subs.items())
    if part == "private":
        scores = holdout.scores_of(session, list(chosen), private, part="private")
    rows = []
    for sid, pinned in chosen.items():
        _, _, method, submitted, _, owner, paper, code, baseline, ev = subs[sid]
        parts = scores.get(sid, {})
        if options.ladder and part == "public":
            raw = {ALL_SPLIT: {"AP": shown[sid]}}
            cells = {sp: {name: {"value": shown[sid] if (sp, name) == (ALL_SPLIT, "AP") else None, "ci": None}
                          for name in COLUMNS} for sp in RESULT_SPLITS}
        else:
            raw = {sp: p.get("metrics") or {} for sp, p in parts.items()}
            cells = {sp: {name: metric_cell(p.get("metrics") or {}, p.get("ci"), int(p.get("n_scenes") or 0), name,
                                            policy) for name in COLUMNS} for sp, p in parts.items()}
        rows.append({"submission_id": sid, "method_name": method, "owner": owner, "paper_url": paper, "code_url": code,
                     "is_baseline": bool(baseline), "pinned": pinned,
                     "submitted_at": submitted.strftime("%Y-%m-%dT%H:%M:%SZ"), "evaluator_version": ev,
                     "splits": cells, "_raw": raw})
    ranked = order_and_rank(rows, sort, split, order)
    for row in ranked:
        row.pop("_raw")
    return ranked


#: what the rule becomes under the hidden-set options (``server/holdout.py``)
LADDER_RULE = ("The Ladder is on: a method's row is the submission that last raised its shown AP on all test scenes "
               "by more than the margin, showing only that AP, rounded to the margin's precision.")
PUBLIC_PART_RULE = "Values are on the public part of the test scenes; the final ranking is on the private part."


def render_json(query: Query, rows: list[dict[str, Any]], options: Any = None) -> bytes:
    rule = " ".join([LADDER_RULE if options is not None and options.ladder else RULE]
                    + ([PUBLIC_PART_RULE] if options is not None and options.private_split else []))
    doc = {"benchmark": query.benchmark, "camera": query.camera, "split": query.split, "sort": query.sort,
           "order": query.order, "rule": rule, "splits": list(RESULT_SPLITS), "columns": list(COLUMNS), "rows": rows}
    return json.dumps(doc, separators=(",", ":")).encode()


#: a text cell starting with one of these is read as a formula by spreadsheets (CSV injection)
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_text(value: Any) -> str:
    """A user-supplied text cell made inert for spreadsheets: formula-like cells get a leading ``'``."""
    text = "" if value is None else str(value)
    return "'" + text if text.startswith(FORMULA_STARTS) else text


def render_csv(rows: list[dict[str, Any]]) -> bytes:
    """The board as CSV; text cells from users (method, owner, URLs) are neutralised (:func:`csv_text`)."""
    buf = io.StringIO()
    header = ["rank", "submission_id", "method_name", "owner", "is_baseline", "paper_url", "code_url",
              "submitted_at", "evaluator_version", "pinned"]
    for sp in RESULT_SPLITS:
        for name in COLUMNS:
            header += [f"{sp}/{name}", f"{sp}/{name}_ci_lo", f"{sp}/{name}_ci_hi"]
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        line = [row["rank"], row["submission_id"], csv_text(row["method_name"]), csv_text(row["owner"]),
                int(row["is_baseline"]), csv_text(row["paper_url"]), csv_text(row["code_url"]), row["submitted_at"],
                csv_text(row["evaluator_version"]), int(row["pinned"])]
        for sp in RESULT_SPLITS:
            cells = row["splits"].get(sp, {})
            for name in COLUMNS:
                cell = cells.get(name) or {"value": None, "ci": None}
                ci = cell["ci"] or [None, None]
                line += ["" if cell["value"] is None else repr(cell["value"]),
                         "" if ci[0] is None else repr(float(ci[0])), "" if ci[1] is None else repr(float(ci[1]))]
        writer.writerow(line)
    return buf.getvalue().encode()


def stamp(session: Session, benchmark: Benchmark, camera: str) -> tuple[Any, ...]:
    """Cheap change detector of a board: (benchmark id, count, max id, max updated_at, detail level,
    when its hidden-set options last changed: the CLI changes them from another process)."""
    row = session.execute(
        select(func.count(Submission.id), func.max(Submission.id), func.max(Submission.updated_at))
        .where(Submission.benchmark_id == benchmark.id, Submission.camera == camera)
    ).one()
    options = holdout.options_of(session, benchmark)
    return (benchmark.id, *row, benchmark.detail_level, None if options is None else options.updated_at,
            None if options is None else options.private_revealed_at)


class LeaderboardCache:
    """Rendered leaderboards keyed by query.

    ``fresh(query)`` returns a body younger than ``ttl_seconds`` without any database access;
    ``get(session, ...)`` re-validates an older body against the board's stamp and rebuilds it
    only when the stamp changed (so the worker's writes in another process are picked up within
    ``ttl_seconds``). ``clear()`` drops everything (called on changes made through the API).
    At most ``max_entries`` bodies and as many aliases are kept (cachetools LRU: the least
    recently used goes first). ``ttl_seconds`` stays a plain attribute, read at every lookup.
    """

    def __init__(self, ttl_seconds: float = 1.0, max_entries: int = 512, settings: Settings | None = None) -> None:
        self.settings = settings  # the precision of the public cells (server.disclosure)
        self._data: LRUCache[Query, tuple[tuple[Any, ...], float, Rendered]] = LRUCache(maxsize=max_entries)
        self._aliases: LRUCache[Query, tuple[float, Rendered]] = LRUCache(maxsize=max_entries)
        self._lock = threading.Lock()
        self.ttl_seconds = ttl_seconds
        self.max_entries = max_entries
        self.hits = self.misses = self.revalidated = 0

    def clear(self) -> None:
        with self._lock:
            self._data.clear()
            self._aliases.clear()

    def fresh(self, query: Query) -> Rendered | None:
        """The cached body if younger than the TTL (no database access), else None."""
        if self.ttl_seconds <= 0:
            return None
        now = time.monotonic()
        with self._lock:  # an LRU lookup reorders the cache
            entry = self._data.get(query)
            alias = self._aliases.get(query)
        if entry is not None and now - entry[1] < self.ttl_seconds:
            self.hits += 1
            return entry[2]
        if alias is not None and now - alias[0] < self.ttl_seconds:
            self.hits += 1
            return alias[1]
        return None

    def alias(self, query: Query, rendered: Rendered) -> None:
        """Also serve ``rendered`` for an equivalent spelling of a query (e.g. default camera)."""
        with self._lock:
            self._aliases[query] = (time.monotonic(), rendered)

    def get(self, session: Session, benchmark: Benchmark, query: Query) -> Rendered:
        """Re-validated or rebuilt body of ``query`` (reads the database)."""
        now = time.monotonic()
        with self._lock:
            entry = self._data.get(query)
        current = stamp(session, benchmark, query.camera)
        if entry is not None and entry[0] == current:
            self.revalidated += 1
            with self._lock:
                self._data[query] = (current, now, entry[2])
            return entry[2]
        self.misses += 1
        rows = build_rows(session, benchmark, query.camera, query.split, query.sort, query.order,
                          Policy.of(benchmark.detail_level, None, self.settings))
        if query.format == "csv":
            body, media = render_csv(rows), "text/csv; charset=utf-8"
        else:
            body, media = render_json(query, rows, holdout.options_of(session, benchmark)), "application/json"
        rendered = Rendered(body, media, '"' + hashlib.sha256(body).hexdigest()[:32] + '"',
                            gzip.compress(body, compresslevel=6, mtime=0) if len(body) >= GZIP_MIN_BYTES else None)
        with self._lock:
            self._data[query] = (current, now, rendered)
        return rendered
