"""What a submission's results show to whom: THE table of what each detail level reveals
(:data:`LEVELS`), and the one function that cuts a :class:`evaluator.results.Results` to it
(:func:`disclose`). The API's ``results`` and list ``summary`` and the leaderboard call it; nothing
else decides which field a level shows.

Every scored scene of a benchmark is a hidden (test) scene, so every field below is about hidden
scenes. The per-suction channel (the 3-D view's outcomes) is ``server.access.may_score_hidden``.

============  ==================  ===========  =====  ==============  ==========  ==============  ===========
level         split metrics       split CI     curve  split outcomes  per scene   scene outcomes  precision
============  ==================  ===========  =====  ==============  ==========  ==============  ===========
``none``      the paper's six     rounded [1]  no     no              no          no              rounded [2]
``per_scene`` all ten             rounded [1]  no     no              all ten     no              rounded [2]
``full``      all ten             exact        yes    yes             all ten     yes             exact
admin         everything, exact (admins see what the worker stored)
============  ==================  ===========  =====  ==============  ==========  ==============  ===========

[1] ``Settings.hidden_ci_decimals`` decimals; withheld (null) for a split of fewer than
``Settings.ci_min_scenes`` scenes, where a percentile bound is one scene's value.
[2] ``Settings.hidden_metric_decimals`` decimals (3 = 0.1 AP points).

The owner of a submission sees what everybody sees: the owner is the one who could probe.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from evaluator.jsonsafe import finite_or_none
from evaluator.protocol import METRIC_NAMES, PAPER_METRICS
from evaluator.results import Results, SceneResults, SplitResults
from server.models import FULL_DETAIL, PER_SCENE_DETAIL, User
from server.settings import Settings


@dataclass(frozen=True)
class Shows:
    """What one detail level shows (one row of the table above)."""

    split_metrics: tuple[str, ...]  # metric names shown per split; the others are null
    split_ci: bool
    curve: bool
    split_failures: bool
    scenes: bool
    scene_failures: bool
    exact: bool  # full float precision and every interval; else rounded as Settings say


#: THE table: detail level -> what it shows (an unknown level shows what ``none`` shows)
LEVELS: dict[str, Shows] = {
    "none": Shows(PAPER_METRICS, split_ci=True, curve=False, split_failures=False, scenes=False,
                  scene_failures=False, exact=False),
    PER_SCENE_DETAIL: Shows(METRIC_NAMES, split_ci=True, curve=False, split_failures=False, scenes=True,
                            scene_failures=False, exact=False),
    FULL_DETAIL: Shows(METRIC_NAMES, split_ci=True, curve=True, split_failures=True, scenes=True,
                       scene_failures=True, exact=True),
}
#: what admins see
EVERYTHING = LEVELS[FULL_DETAIL]


@dataclass(frozen=True)
class Policy:
    """What to show (:class:`Shows`) and how precisely (from :class:`server.settings.Settings`)."""

    shows: Shows
    metric_decimals: int = 3
    ci_decimals: int = 2
    ci_min_scenes: int = 10
    admin: bool = False  # admins also see past the hidden-set options (server/holdout.py)
    private_fraction: float = 0.5
    ladder_margin: float = 0.01

    @classmethod
    def of(cls, level: str, user: User | None, settings: Settings | None) -> Policy:
        """The policy of a benchmark at detail ``level`` for ``user`` (admins: everything)."""
        admin = user is not None and bool(user.is_admin)
        shows = EVERYTHING if admin else LEVELS.get(level, LEVELS["none"])
        if settings is None:
            return cls(shows, admin=admin)
        return cls(shows, settings.hidden_metric_decimals, settings.hidden_ci_decimals, settings.ci_min_scenes,
                   admin, settings.private_fraction, settings.ladder_margin)


def rounded(value: float | None, decimals: int) -> float | None:
    """``value`` rounded to ``decimals`` (None stays None)."""
    return None if value is None else round(float(value), decimals)


def shown_value(name: str, value: float | None, policy: Policy) -> float | None:
    """A split metric as ``policy`` shows it: null unless the level shows ``name``, rounded unless exact."""
    if policy.shows.exact:
        return value
    return rounded(value, policy.metric_decimals) if name in policy.shows.split_metrics else None


def shown_interval(name: str, pair: list[float | None] | None, n_scenes: int,
                   policy: Policy) -> list[float | None] | None:
    """A split metric's bootstrap interval as ``policy`` shows it (null below ``ci_min_scenes`` scenes)."""
    if not pair:
        return None
    pair = [pair[0], pair[-1]]
    if policy.shows.exact:
        return pair
    if not policy.shows.split_ci or name not in policy.shows.split_metrics or n_scenes < policy.ci_min_scenes:
        return None
    return [rounded(x, policy.ci_decimals) for x in pair]


def split_view(split: SplitResults, policy: Policy) -> SplitResults:
    """One split's aggregate as ``policy`` shows it."""
    shows = policy.shows
    if shows.exact:
        return split
    metrics = {name: shown_value(name, v, policy) for name, v in split.metrics.items()}
    ci = None
    if split.ci is not None:
        ci = {name: shown_interval(name, pair, split.n_scenes, policy) or [None, None] for name, pair in split.ci.items()}
        if all(pair == [None, None] for pair in ci.values()):
            ci = None
    return SplitResults(metrics=metrics, ci=ci, curve=split.curve if shows.curve else None,
                        failures=split.failures if shows.split_failures else {}, n_scenes=split.n_scenes)


def scene_view(scene: SceneResults, policy: Policy) -> SceneResults:
    """One scene's metrics as ``policy`` shows them (never per-object data unless exact)."""
    if policy.shows.exact:
        return scene
    return SceneResults(scene_id=scene.scene_id, split=scene.split,
                        metrics={k: rounded(v, policy.metric_decimals) for k, v in scene.metrics.items()},
                        failures=scene.failures if policy.shows.scene_failures else None)


def disclose(results: Results, policy: Policy) -> Results:
    """``results`` cut to what ``policy`` shows (the API's ``results`` and ``summary``)."""
    scenes = None
    if policy.shows.scenes and results.scenes is not None:
        scenes = [scene_view(s, policy) for s in results.scenes]
    return results.model_copy(update={"splits": {k: split_view(v, policy) for k, v in results.splits.items()},
                                      "scenes": scenes})


def metric_cell(metrics: dict[str, Any], ci: dict[str, list[float]] | None, n_scenes: int, name: str,
                policy: Policy) -> dict[str, Any]:
    """A leaderboard cell ``{value, ci}`` of one metric as ``policy`` shows it."""
    value = finite_or_none(metrics.get(name))
    pair = (ci or {}).get(name)
    pair = None if not pair else [finite_or_none(pair[0]), finite_or_none(pair[-1])]
    return {"value": shown_value(name, value, policy), "ci": shown_interval(name, pair, n_scenes, policy)}


def mostly_empty(report: dict[str, Any], detail_level: str, settings: Settings) -> str | None:
    """Why a validated submission is refused as a probe, or None: on a benchmark whose hidden scenes
    are hidden (level below ``full``), fewer than ``settings.min_nonempty_view_fraction`` of the
    expected views have any row (one probe row among empty views reads a hidden suction's outcome
    off the per-scene metrics). ``report``: :meth:`evaluator.validate.ValidationReport.to_dict`."""
    if detail_level == FULL_DETAIL:
        return None
    counts = report.get("counts") or {}
    expected = int(counts.get("expected_views") or 0)
    empty = sum(int(w.get("count") or 0) for w in report.get("warnings") or [] if w.get("code") == "empty_views")
    with_rows = int(counts.get("checked_files") or 0) - empty
    if expected <= 0 or with_rows >= settings.min_nonempty_view_fraction * expected:
        return None
    return (f"refused: only {with_rows} of the {expected} expected views ({100 * with_rows / expected:.1f} %) have any "
            f"suction; a submission to a benchmark with hidden test scenes must fill at least "
            f"{100 * settings.min_nonempty_view_fraction:g} % of its views (mostly empty submissions probe the hidden "
            "ground truth)")


__all__ = [
    "EVERYTHING",
    "LEVELS",
    "Policy",
    "Shows",
    "disclose",
    "metric_cell",
    "mostly_empty",
    "rounded",
    "scene_view",
    "shown_interval",
    "shown_value",
    "split_view",
]
