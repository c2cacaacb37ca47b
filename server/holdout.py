"""The options an organiser switches on per benchmark against adaptive overfitting (docs/HIDDEN.md):

- **the private part**: a deterministic secret partition of each test split's scenes into a public
  and a private part (:func:`private_scenes`: the scenes ordered by HMAC-SHA256 of the benchmark's
  server-side secret, the first ``Settings.private_fraction`` of each split private). Every public
  feedback (a submission's results, the board) is computed on the public part only
  (:func:`public_part`); the ranking on the private part (:func:`part_metrics`) is shown to admins
  only until an admin reveals it (audited).
- **the Ladder** (Blum & Hardt, ICML 2015): a method's shown score changes only when a new
  submission's score beats its best shown score by more than ``Settings.ladder_margin``; the shown
  value is rounded to the margin's precision (:func:`ladder`).

Per-scene metrics are means over the scene's views (PROTOCOL §5) and every scene of a benchmark
has the same number of views, so a part's metric is the mean of its scenes' metrics.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from sqlalchemy.orm import Session

from evaluator.jsonsafe import finite_or_none
from evaluator.protocol import METRIC_NAMES
from evaluator.results import ALL_SPLIT, Results, SceneResults, SplitResults, split_order
from server.models import Benchmark, BenchmarkOptions, utcnow

#: the options' names as the admin API and CLI spell them
OPTION_NAMES = ("ladder", "private_split")


def options_of(session: Session, benchmark: Benchmark) -> BenchmarkOptions | None:
    """The benchmark's options row (None: every option off)."""
    return session.get(BenchmarkOptions, benchmark.id)


def set_options(session: Session, benchmark: Benchmark, ladder: bool | None = None,
                private_split: bool | None = None) -> tuple[BenchmarkOptions, dict[str, Any]]:
    """Switch options on or off; returns the row and ``{option: [old, new]}`` of what changed.

    The secret is made when the private part is first switched on and then kept (a new secret
    would move scenes that earlier feedback touched into the private part)."""
    row = options_of(session, benchmark)
    if row is None:
        row = BenchmarkOptions(benchmark_id=benchmark.id, ladder=False, private_split=False, updated_at=utcnow())
        session.add(row)
    changed: dict[str, Any] = {}
    for name, value in (("ladder", ladder), ("private_split", private_split)):
        if value is not None and bool(getattr(row, name)) != value:
            changed[name] = [bool(getattr(row, name)), value]
            setattr(row, name, value)
    if row.private_split and not row.split_secret:
        row.split_secret = secrets.token_hex(32)
    row.updated_at = utcnow()
    session.flush()
    return row, changed


def private_scenes(benchmark: Benchmark, options: BenchmarkOptions | None, fraction: float) -> frozenset[int]:
    """The private scenes of ``benchmark`` (empty unless its private part is on): per test split,
    the ``round(fraction * n)`` scenes (at least one, at most n - 1) first in HMAC order."""
    if options is None or not options.private_split or not options.split_secret:
        return frozenset()
    key = bytes.fromhex(options.split_secret)
    out: set[int] = set()
    for split, ids in sorted((benchmark.splits or {}).items()):
        scenes = sorted({int(s) for s in ids})
        if len(scenes) < 2:
            continue
        k = min(len(scenes) - 1, max(1, round(fraction * len(scenes))))
        ranked = sorted(scenes, key=lambda s: hmac.new(key, f"{benchmark.name}:{split}:{s}".encode(),
                                                      hashlib.sha256).hexdigest())
        out.update(ranked[:k])
    return frozenset(out)


def _mean(values: Iterable[Any]) -> float | None:
    kept = [v for v in (finite_or_none(x) for x in values) if v is not None]
    return math.fsum(kept) / len(kept) if kept else None


def part_metrics(scenes: Sequence[tuple[int, str, Mapping[str, Any]]], keep: Iterable[int]) -> dict[str, dict[str, Any]]:
    """``{split: {"metrics", "n_scenes"}}`` ("all" first) over the scenes in ``keep`` of
    ``scenes`` = (scene id, split, metrics) rows: each metric the mean of the scenes' metrics."""
    wanted = set(keep)
    groups: dict[str, list[Mapping[str, Any]]] = {ALL_SPLIT: []}
    for sid, split, metrics in scenes:
        if sid in wanted:
            groups[ALL_SPLIT].append(metrics)
            groups.setdefault(split, []).append(metrics)
    return {name: {"metrics": {m: _mean(row.get(m) for row in groups[name]) for m in METRIC_NAMES},
                   "n_scenes": len(groups[name])} for name in split_order(list(groups))}


def public_part(results: Results, private: frozenset[int]) -> Results:
    """``results`` recomputed on its public scenes only: split metrics from the public scenes'
    metrics, no interval or curve (they would need the private scenes' arrays), the failure counts
    of public scenes, and only the public scenes listed."""
    scenes = [s for s in results.scenes or [] if s.scene_id not in private]
    rows = [(s.scene_id, s.split, s.metrics) for s in scenes]
    parts = part_metrics(rows, [s.scene_id for s in scenes])
    splits = {}
    for name, part in parts.items():
        failures: dict[str, int] = {}
        for s in scenes:
            if name in (ALL_SPLIT, s.split):
                for k, v in (s.failures or {}).items():
                    failures[k] = failures.get(k, 0) + int(v)
        splits[name] = SplitResults(metrics=part["metrics"], ci=None, curve=None, failures=failures,
                                    n_scenes=part["n_scenes"])
    return results.model_copy(update={"splits": splits, "scenes": [SceneResults.model_validate(s.model_dump())
                                                                  for s in scenes]})


def ladder(scores: Iterable[tuple[int, float | None]], margin: float) -> dict[int, tuple[int, float] | None]:
    """The Ladder over one method's submissions in submission order: ``{submission id: (the
    submission shown after it, the shown score)}`` (None until a first score). A score replaces
    the shown one only when it is greater than the best shown score plus ``margin``; the shown
    score is the new score rounded to the margin's precision (0.01 -> 2 decimals)."""
    decimals = max(0, -math.floor(math.log10(margin)))
    best: tuple[int, float] | None = None
    out: dict[int, tuple[int, float] | None] = {}
    for sid, score in scores:
        value = finite_or_none(score)
        if value is not None and (best is None or value > best[1] + margin):
            best = (sid, round(value, decimals))
        out[sid] = best
    return out


def scores_of(session: Session, submission_ids: Sequence[int], private: frozenset[int],
              part: str = "public") -> dict[int, dict[str, dict[str, Any]]]:
    """``{submission id: {split: {"metrics", "n_scenes", "ci"}}}`` of the current runs: the stored
    split rows when there is no private part, else the mean over the ``part`` ("public" or
    "private") scenes' stored metrics (no interval)."""
    from sqlalchemy import select

    from server.models import SceneResult, SplitResult, Submission

    ids = list(submission_ids)
    if not ids:
        return {}
    out: dict[int, dict[str, dict[str, Any]]] = {sid: {} for sid in ids}
    if not private:
        q = (select(SplitResult.submission_id, SplitResult.split, SplitResult.metrics, SplitResult.n_scenes,
                    SplitResult.ci)
             .join(Submission, (Submission.id == SplitResult.submission_id) & (Submission.run == SplitResult.run))
             .where(SplitResult.submission_id.in_(ids)))
        for sid, split, metrics, n, ci in session.execute(q):
            out[sid][split] = {"metrics": metrics or {}, "n_scenes": n, "ci": ci}
        return out
    q = (select(SceneResult.submission_id, SceneResult.scene_id, SceneResult.split, SceneResult.metrics)
         .join(Submission, (Submission.id == SceneResult.submission_id) & (Submission.run == SceneResult.run))
         .where(SceneResult.submission_id.in_(ids)))
    rows: dict[int, list[tuple[int, str, Mapping[str, Any]]]] = {sid: [] for sid in ids}
    for sid, scene, split, metrics in session.execute(q):
        rows[sid].append((scene, split, metrics or {}))
    for sid, scenes in rows.items():
        keep = [s for s, _, _ in scenes if (s in private) == (part == "private")]
        out[sid] = {k: {**v, "ci": None} for k, v in part_metrics(scenes, keep).items()} if scenes else {}
    return out


def ladder_view(results: Results, shown: float | None) -> Results:
    """A submission's feedback under the Ladder: the method's shown AP on all scenes, nothing else."""
    metrics = {m: (shown if m == "AP" else None) for m in METRIC_NAMES}
    n = results.splits[ALL_SPLIT].n_scenes if ALL_SPLIT in results.splits else 0
    return results.model_copy(update={"splits": {ALL_SPLIT: SplitResults(metrics=metrics, n_scenes=n)},
                                      "scenes": None})


def feedback(session: Session, sub: Any, results: Results, fraction: float, margin: float) -> Results:
    """What a non-admin learns of ``sub``'s ``results`` under its benchmark's options: the public
    part only (private part on, not revealed), and under the Ladder only the method's shown AP as
    of this submission (over the method's finished submissions, public or not, in submission order)."""
    from sqlalchemy import select

    from server import pins
    from server.models import Submission

    options = options_of(session, sub.benchmark)
    if options is None:
        return results
    private = private_scenes(sub.benchmark, options, fraction) if options.private_revealed_at is None else frozenset()
    if private:
        results = public_part(results, private)
    if not options.ladder:
        return results
    key = pins.method_key(sub.owner_id, sub.method_name)
    mine = [(sid, method) for sid, method in session.execute(
        select(Submission.id, Submission.method_name).where(
            Submission.owner_id == sub.owner_id, Submission.benchmark_id == sub.benchmark_id,
            Submission.camera == sub.camera, Submission.status == "finished")
        .order_by(Submission.submitted_at, Submission.id))
        if pins.method_key(sub.owner_id, method) == key]
    scores = scores_of(session, [sid for sid, _ in mine], private)
    steps = ladder(((sid, scores[sid].get(ALL_SPLIT, {}).get("metrics", {}).get("AP")) for sid, _ in mine), margin)
    best = steps.get(sub.id)
    return ladder_view(results, None if best is None else best[1])


__all__ = ["OPTION_NAMES", "feedback", "ladder", "ladder_view", "options_of", "part_metrics", "private_scenes", "public_part", "scores_of", "set_options"]
