"""Assertions shared by the worker tests: service results equal the offline evaluator's."""

from __future__ import annotations

import math
from typing import Any

from tests.worker import helpers


def assert_metrics_equal(got: dict[str, float], want: dict[str, float], where: str) -> None:
    assert set(got) == set(want), f"{where}: metric names differ: {sorted(got)} vs {sorted(want)}"
    for name, value in want.items():
        assert math.isclose(got[name], value, rel_tol=0, abs_tol=1e-12), f"{where} {name}: {got[name]} != {value}"


def assert_finished_like_reference(settings: Any, submission_id: int, reference: dict[str, Any]) -> dict[str, Any]:
    """Finished, one scene row per scene, summary/split rows equal to ``evaluate()`` on the same files."""
    st = helpers.state(settings, submission_id)
    assert st["status"] == "finished", st
    scenes = reference["scene_ids"]
    rows_of_run = [r for r in helpers.scene_rows(settings, submission_id) if r[0] == st["run"]]
    assert rows_of_run == [(st["run"], s) for s in sorted(scenes)]  # exactly one row per scene
    assert st["done"] == st["total"] == len(scenes)
    ref = {split: v["metrics"] for split, v in reference["summary"]["splits"].items()}  # offline Results
    assert list(st["summary"]["splits"]) == list(ref)  # the stored list-view summary: the same model
    for split, metrics in ref.items():
        assert_metrics_equal(st["summary"]["splits"][split]["metrics"], metrics, f"summary {split}")
    rows = helpers.split_results(settings, submission_id)
    assert set(rows) == set(ref) and "all" in rows
    for split, metrics in ref.items():
        assert_metrics_equal(rows[split]["metrics"], metrics, f"SplitResult {split}")
        want = len(scenes) if split == "all" else sum(1 for s in scenes if _split(reference, s) == split)
        assert rows[split]["n_scenes"] == want
    for row in rows.values():
        assert len(row["curve"]) == 50 and all(len(r) == 4 for r in row["curve"])
        for name, (lo, hi) in row["ci"].items():
            assert lo - 1e-12 <= hi, name
    return st


def _split(reference: dict[str, Any], scene_id: int) -> str:
    for split, ids in reference.get("splits", {}).items():
        if scene_id in ids:
            return split
    from evaluator.dataset import load_manifest

    return load_manifest(reference["root"]).split_of(scene_id)
