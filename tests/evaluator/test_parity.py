"""Parity with the official evaluator on every golden case (PROTOCOL.md §7 tolerances).

Cases are discovered from ``../shared/golden/*/`` (each: dataset/, submissions/<name>/,
official/<name>/{res.npy, summary.json, details/}); nothing is copied into the repository.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest

from evaluator import kernels
from evaluator import protocol as P
from evaluator.dataset import Dataset
from evaluator.evaluate import build_summary, score_submission_scene
from evaluator.submission import open_submission, parse_member
from tests.fixtures.datasets import GOLDEN_DIR


def _cases() -> list[tuple[str, str]]:
    out = []
    for case in sorted(GOLDEN_DIR.glob("*/")):
        for sub in sorted((case / "official").glob("*/")):
            if (case / "submissions" / sub.name).is_dir():
                out.append((case.name, sub.name))
    return out


CASES = _cases()


def _scenes_and_camera(sub_dir: Path) -> tuple[list[int], str]:
    with open_submission(sub_dir) as r:
        parsed = [parse_member(m) for m in r.members()]
    parsed = [p for p in parsed if p]
    scenes = sorted({p[1] for p in parsed})
    cameras = {p[2] for p in parsed}
    assert len(cameras) == 1
    return scenes, cameras.pop()


#: both implementations of the inner loops must reproduce the official numbers: the compiled
#: kernels (when built) and the numpy path they fall back to (see evaluator.kernels)
PATHS = ["compiled", "numpy"] if kernels.active() is not None else ["numpy"]
PARAMS = [(c, s, path) for c, s in CASES for path in PATHS]


@pytest.fixture(scope="module", params=PARAMS, ids=[f"{c}-{s}-{p}" for c, s, p in PARAMS])
def scored(request):
    case, name, path = request.param
    root = GOLDEN_DIR / case
    sub_dir = root / "submissions" / name
    scenes, camera = _scenes_and_camera(sub_dir)
    ds = Dataset(root / "dataset")
    mode = kernels.disabled() if path == "numpy" else contextlib.nullcontext()
    with open_submission(sub_dir) as reader, mode:
        results = [score_submission_scene(ds, reader, s, camera, keep_nms=True) for s in scenes]
    return root / "official" / name, ds, scenes, camera, results


def test_golden_cases_exist():
    assert CASES, f"no golden cases found under {GOLDEN_DIR}"


def test_res_matches_official(scored):
    official, _, _, _, results = scored
    res = np.stack([r.res for r in results])
    expected = np.load(official / "res.npy")
    assert res.shape == expected.shape
    assert res.dtype == np.float64
    np.testing.assert_allclose(res, expected, rtol=0, atol=1e-12)


def test_every_decision_matches_official(scored):
    official, _, scenes, _, results = scored
    mismatches = []
    for scene_id, result in zip(scenes, results):
        for d in result.views:
            g = np.load(official / "details" / P.scene_dir(scene_id) / f"{P.view_name(d.view)}.npz")
            checks = {
                "nms": d.nms.shape == g["nms"].shape and np.array_equal(d.nms, g["nms"]),
                "rows": d.rows.shape == g["rows"].shape and np.array_equal(d.rows, g["rows"]),
                "obj_index": np.array_equal(d.obj_index, g["obj_index"]),
                "collision": np.array_equal(d.collision, g["collision"]),
            }
            if checks["rows"]:
                checks["seal"] = np.allclose(d.seal, g["seal"], rtol=0, atol=1e-9, equal_nan=True)
                checks["wrench"] = np.allclose(d.wrench, g["wrench"], rtol=0, atol=1e-9, equal_nan=True)
            bad = [k for k, ok in checks.items() if not ok]
            if bad:
                mismatches.append((scene_id, d.view, bad))
    assert not mismatches, f"{len(mismatches)} views differ, first: {mismatches[:5]}"


def test_summary_matches_official(scored):
    official, ds, scenes, camera, results = scored
    res = np.stack([r.res for r in results])
    summary = build_summary(res, scenes, camera, ds.manifest, n_boot=50)
    expected = json.loads((official / "summary.json").read_text())
    for section in ("overall", "per_split", "per_scene"):
        exp = expected[section] if section == "overall" else expected[section]
        got = summary[section]
        if section == "overall":
            exp, got = {"_": exp}, {"_": got}
        for key, metrics in exp.items():
            for name, value in metrics.items():
                assert got[key][name] == pytest.approx(value, abs=1e-12), (section, key, name)


def test_cli_eval_reproduces_first_case(tmp_path, capsys):
    from suctionboard.cli import main

    case, name = CASES[0]
    root = GOLDEN_DIR / case
    scenes, camera = _scenes_and_camera(root / "submissions" / name)
    rc = main(["eval", "--root", str(root / "dataset"), "--dump", str(root / "submissions" / name),
               "--camera", camera, "--scenes", ",".join(map(str, scenes)), "--out", str(tmp_path), "--quiet"])
    assert rc == 0
    np.testing.assert_allclose(np.load(tmp_path / "res.npy"), np.load(root / "official" / name / "res.npy"),
                               rtol=0, atol=1e-12)
    summary = json.loads((tmp_path / "summary.json").read_text())
    expected = json.loads((root / "official" / name / "summary.json").read_text())
    assert summary["overall"]["AP"] == pytest.approx(expected["overall"]["AP"], abs=1e-12)
    out = capsys.readouterr().out
    assert f"{100 * expected['overall']['AP']:.2f}" in out


def test_cli_eval_rejects_invalid_edge_submission_unless_allowed(tmp_path):
    from suctionboard.cli import main

    edge = [c for c in CASES if c[1] == "edge"]
    if not edge:
        pytest.skip("no edge case in the golden data")
    case, name = edge[0]
    root = GOLDEN_DIR / case
    scenes, camera = _scenes_and_camera(root / "submissions" / name)
    args = ["eval", "--root", str(root / "dataset"), "--dump", str(root / "submissions" / name),
            "--camera", camera, "--scenes", ",".join(map(str, scenes)), "--quiet"]
    assert main(args) == 1
