"""The one results model: what the CLI writes to ``OUT/summary.json``, what the worker stores,
what the API's ``results`` (and, without per-scene rows and curves, the list view's ``summary``)
return and what the web pages read. Built by ONE function, :func:`build_results`, from the
(S,V,50,4) precision@k stack of PROTOCOL.md §5.

Layout (JSON Schema: ``docs/results.schema.json``, regenerate with
``python -m evaluator.results --schema > docs/results.schema.json``)::

    {"protocol_id", "evaluator_version", "benchmark", "camera", "gt_sha256", "run",
     "splits": {"all": S, "test_seen": S, ...},        # "all" = every scored scene
     "scenes": [{"scene_id", "split", "metrics", "failures", "per_object", "exact_rechecks"}, ...]}
    S = {"metrics": {AP, AP_0.2 … AP_top1_0.8}, "ci": {name: [lo, hi]} | null,
         "curve": (50 x 4) mean precision@k | null, "failures": {outcome: count}, "n_scenes"}

Metric values are fractions in [0, 1]; an undefined one (no view) is ``null`` (never NaN: see
:mod:`evaluator.jsonsafe`). The official evaluator's ``summary.json`` layout
(``overall``/``per_split``/``per_scene``) is :meth:`Results.to_official`.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, field_validator

from . import protocol as P
from .jsonsafe import json_safe

#: key of the split that holds every scored scene
ALL_SPLIT = "all"

#: a metric value (fraction in [0, 1]) or None when undefined; NaN/inf arrive as None
Metric = Annotated[float | None, BeforeValidator(json_safe)]

_METRICS_SCHEMA = {"required": list(P.METRIC_NAMES), "propertyNames": {"enum": list(P.METRIC_NAMES)}}


def _check_metric_names(value: dict[str, Any]) -> dict[str, Any]:
    if set(value) != set(P.METRIC_NAMES):
        raise ValueError(f"metrics must have exactly the names {list(P.METRIC_NAMES)}, got {sorted(value)}")
    return {name: value[name] for name in P.METRIC_NAMES}


class SplitResults(BaseModel):
    """Aggregate of one split (or of ``all`` scenes)."""

    model_config = ConfigDict(extra="forbid")

    metrics: dict[str, Metric] = Field(description="the ten protocol metrics (fractions)",
                                       json_schema_extra=_METRICS_SCHEMA)
    ci: dict[str, Annotated[list[Metric], Field(min_length=2, max_length=2)]] | None = Field(
        None, description="95% percentile bootstrap interval [lo, hi] of each metric over scenes; "
                          "null when no bootstrap was run", json_schema_extra=_METRICS_SCHEMA)
    curve: list[Annotated[list[Metric], Field(min_length=len(P.THRESHOLDS), max_length=len(P.THRESHOLDS))]] | None = Field(
        None, description=f"mean precision@k, {P.TOP_K} rows (k = 1..{P.TOP_K}) x {len(P.THRESHOLDS)} "
                          f"thresholds {list(P.THRESHOLDS)}; null in the list view's summary")
    failures: dict[str, int] = Field(default_factory=dict,
                                     description="outcome counts of the top-50 ranked slots, summed over scenes")
    n_scenes: int = Field(ge=0)

    @field_validator("metrics", "ci")
    @classmethod
    def _names(cls, value: dict[str, Any] | None) -> dict[str, Any] | None:
        return None if value is None else _check_metric_names(value)


class SceneResults(BaseModel):
    """One scene's metrics and breakdown."""

    model_config = ConfigDict(extra="forbid")

    scene_id: int
    split: str
    metrics: dict[str, Metric] = Field(json_schema_extra=_METRICS_SCHEMA)
    failures: dict[str, int] | None = None
    per_object: dict[str, dict[str, Metric]] | None = Field(
        None, description="object id -> {AP, kept, collided} (offline evaluation only)")
    exact_rechecks: dict[str, int] | None = Field(None, description="knife-edge re-checks (offline evaluation only)")

    @field_validator("metrics")
    @classmethod
    def _names(cls, value: dict[str, Any]) -> dict[str, Any]:
        return _check_metric_names(value)


class Results(BaseModel):
    """Results of one evaluation (a CLI run or a submission's run)."""

    model_config = ConfigDict(extra="forbid")

    protocol_id: str = P.PROTOCOL_ID
    evaluator_version: str | None = None
    benchmark: str | None = None
    camera: str | None = None
    gt_sha256: str | None = None
    run: int | None = Field(None, description="the submission's run (service only)")
    splits: dict[str, SplitResults] = Field(description=f'"{ALL_SPLIT}" (every scored scene) and each split present')
    scenes: list[SceneResults] | None = Field(
        None, description="per scene, by scene id; null when the benchmark's detail level hides them")

    def to_official(self) -> dict[str, Any]:
        """The official evaluator's ``summary.json`` layout: ``overall``, ``per_split`` (test
        splits and train, in protocol order) and ``per_scene`` (``str(scene_id)`` keys)."""
        return {
            "overall": dict(self.splits[ALL_SPLIT].metrics),
            "per_split": {k: dict(v.metrics) for k, v in self.splits.items() if k != ALL_SPLIT},
            "per_scene": {str(s.scene_id): dict(s.metrics) for s in self.scenes or []},
        }

    def to_json(self) -> str:
        """Strict JSON (no NaN), indented, as written to ``summary.json``."""
        return json.dumps(self.model_dump(mode="json"), indent=1, allow_nan=False)

    def brief(self) -> dict[str, Any]:
        """This model without per-scene rows and curves (the list view's ``summary``)."""
        return self.model_dump(mode="json", exclude={"scenes": True, "splits": {"__all__": {"curve"}}})


def split_order(names: Sequence[str]) -> list[str]:
    """``all`` first, then the protocol's test splits, ``train``, and any other name alphabetically."""
    known = [ALL_SPLIT, *P.TEST_SPLITS, "train"]
    return [n for n in known if n in names] + sorted(n for n in names if n not in known)


def _sum_failures(parts: Sequence[Mapping[str, Any] | None]) -> dict[str, int]:
    total: dict[str, int] = {}
    for part in parts:
        for key, value in (part or {}).items():
            if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
                total[str(key)] = total.get(str(key), 0) + int(value)
    return total


def build_results(res: np.ndarray, scene_ids: Sequence[int], manifest: Any = None, *,
                  splits: Mapping[int, str] | Callable[[int], str] | None = None,
                  camera: str | None = None, n_boot: int = 1000, seed: int = 0,
                  breakdowns: Mapping[int, Mapping[str, Any]] | None = None,
                  evaluator_version: str | None = None, benchmark: str | None = None,
                  gt_sha256: str | None = None, run: int | None = None) -> Results:
    """THE way to make :class:`Results`.

    ``res``: float (S,V,50,4) precision@k stack, scene ``i`` = ``scene_ids[i]``. Each scene's split
    comes from ``splits`` (a mapping or function of the scene id) or else from ``manifest.split_of``
    (an :class:`evaluator.dataset.Manifest`; the official ranges without one). ``n_boot`` > 0 gives
    every split a scene-bootstrap CI (seeded with ``seed``); 0 gives ``ci = None``.
    ``breakdowns``: scene id -> a :meth:`evaluator.scene.SceneResult.breakdown`-like dict whose
    ``failures`` (and, when present, ``per_object``/``exact_rechecks``) are kept per scene and summed
    per split. ``benchmark`` and ``gt_sha256`` default to the manifest's, ``evaluator_version``
    to this evaluator's.
    """
    from . import __version__
    from .aggregate import bootstrap_ci, metrics  # here: the model alone (server, web) needs no aggregation

    res = np.asarray(res, dtype=np.float64)
    ids = [int(s) for s in scene_ids]
    if res.shape[0] != len(ids):
        raise ValueError(f"{res.shape[0]} result rows for {len(ids)} scene ids")
    if splits is None:
        split_of: Callable[[int], str] = manifest.split_of if manifest is not None else P.split_of_scene
    elif isinstance(splits, Mapping):
        split_of = splits.__getitem__
    else:
        split_of = splits
    scene_split = [str(split_of(s)) for s in ids]
    breakdowns = breakdowns or {}
    groups: dict[str, list[int]] = {ALL_SPLIT: list(range(len(ids)))}
    for i, split in enumerate(scene_split):
        groups.setdefault(split, []).append(i)

    out_splits: dict[str, SplitResults] = {}
    for name in split_order(list(groups)):
        idx = groups[name]
        sub = res[idx]
        out_splits[name] = SplitResults(
            metrics=metrics(sub),
            ci=bootstrap_ci(sub, n_boot=n_boot, seed=seed) if n_boot > 0 else None,
            curve=json_safe(sub.mean(axis=(0, 1))) if sub.size else None,
            failures=_sum_failures([(breakdowns.get(ids[i]) or {}).get("failures") for i in idx]),
            n_scenes=len(idx),
        )
    scenes = []
    for i, sid in enumerate(ids):
        b = breakdowns.get(sid) or {}
        scenes.append(SceneResults(scene_id=sid, split=scene_split[i], metrics=metrics(res[i]),
                                   failures=json_safe(b.get("failures")), per_object=json_safe(b.get("per_object")),
                                   exact_rechecks=json_safe(b.get("exact_rechecks"))))
    return Results(
        evaluator_version=evaluator_version if evaluator_version is not None else __version__,
        camera=camera, run=run,
        benchmark=benchmark if benchmark is not None else getattr(manifest, "name", None),
        gt_sha256=gt_sha256 if gt_sha256 is not None else getattr(manifest, "gt_sha256", None),
        splits=out_splits, scenes=scenes,
    )


def json_schema() -> dict[str, Any]:
    """The JSON Schema of :class:`Results` (what ``docs/results.schema.json`` holds)."""
    schema = Results.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "suctionboard/results.schema.json"
    return schema


def schema_text() -> str:
    """:func:`json_schema` as the committed file's text (sorted keys, trailing newline)."""
    return json.dumps(json_schema(), indent=2, sort_keys=True) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m evaluator.results --schema``: print the JSON Schema."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args != ["--schema"]:
        print("usage: python -m evaluator.results --schema", file=sys.stderr)
        return 2
    sys.stdout.write(schema_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
