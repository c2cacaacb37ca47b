"""Parity with the official evaluator on every golden case (PROTOCOL.md §7 tolerances).

The cases are the repository's copy of the official material (``tests/golden/``, see its README):
each dataset whole, the submissions and per-view details thinned to the views listed in the
manifest, ``res.npy`` and ``summary.json`` whole. New cases are picked up from the manifest.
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
from evaluator.evaluate import score_submission_scene
from evaluator.results import build_results
from evaluator.submission import open_submission, parse_member
from tests.fixtures.results_schema import assert_valid_results
from tests.golden import store

pytestmark = pytest.mark.slow  # bin/run-tests --fast leaves it out: it scores every golden and edge case (the longest evaluator module; the full run and .ci/no-fma run it)

CASES = store.cases()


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
PARAMS = [(c, path) for c in CASES for path in PATHS]


@pytest.fixture(scope="module", params=PARAMS, ids=[f"{c.id}-{p}" for c, p in PARAMS])
def scored(request, golden_dir):
    case, path = request.param
    root = golden_dir / case.case
    sub_dir = golden_dir / case.submission
    scenes, camera = _scenes_and_camera(sub_dir)
    ds = Dataset(root / "dataset")
    mode = kernels.disabled() if path == "numpy" else contextlib.nullcontext()
    with open_submission(sub_dir) as reader, mode:
        # each parameter really runs its own path (the two branches must not score the same way)
        assert (kernels.active() is None) == (path == "numpy"), (path, kernels.active())
        results = [score_submission_scene(ds, reader, s, camera, views=case.views, keep_nms=True) for s in scenes]
    return root / "official" / case.name, ds, scenes, camera, results, case


def test_golden_cases_exist():
    names = {c.case for c in CASES}
    assert {"tiny", "tiny-f32"} <= names, names
    assert all(len(c.views) >= 32 for c in CASES)


def test_res_matches_official(scored):
    official, _, _, _, results, case = scored
    res = np.stack([r.res for r in results])
    expected = np.load(official / "res.npy")[:, list(case.views)]
    assert res.shape == expected.shape
    assert res.dtype == np.float64
    np.testing.assert_allclose(res, expected, rtol=0, atol=1e-12)


def test_every_decision_matches_official(scored):
    official, _, scenes, _, results, _ = scored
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
    """The aggregation of the official ``res`` (all views) reproduces the official summary."""
    official, ds, scenes, camera, _, _ = scored
    res = np.load(official / "res.npy")
    summary = build_results(res, scenes, ds.manifest, camera=camera, n_boot=50).to_official()
    expected = json.loads((official / "summary.json").read_text())
    assert expected["per_scene"] and expected["per_split"]
    pairs = [(expected["overall"], summary["overall"])]
    pairs += [(m, summary["per_split"][k]) for k, m in expected["per_split"].items()]
    pairs += [(m, summary["per_scene"][k]) for k, m in expected["per_scene"].items()]
    for exp, got in pairs:
        assert set(exp) == set(P.METRIC_NAMES)
        for name, value in exp.items():
            assert got[name] == pytest.approx(value, abs=1e-12), name


def test_cli_eval_reproduces_first_case(golden_dir, tmp_path, capsys):
    """The whole CLI (validate, score, aggregate, write) on the kept views of the first case."""
    from suctionboard.cli import main

    case = next(c for c in CASES if c.name == "clean")
    ds, sub = store.renumbered_view_subset(golden_dir, case, tmp_path / "in")
    scenes, camera = _scenes_and_camera(sub)
    official = golden_dir / case.case / "official" / case.name
    rc = main(["eval", "--root", str(ds), "--dump", str(sub), "--camera", camera,
               "--scenes", ",".join(map(str, scenes)), "--out", str(tmp_path / "out"), "--quiet"])
    assert rc == 0
    expected_res = np.load(official / "res.npy")[:, list(case.views)]
    np.testing.assert_allclose(np.load(tmp_path / "out" / "res.npy"), expected_res, rtol=0, atol=1e-12)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert_valid_results(summary)
    ap = float(np.mean(expected_res))  # AP: mean precision over views, k and thresholds (PROTOCOL §5)
    assert summary["splits"]["all"]["metrics"]["AP"] == pytest.approx(ap, abs=1e-12)
    out = capsys.readouterr().out
    assert f"{100 * ap:.2f}" in out
    rc = main(["eval", "--root", str(ds), "--dump", str(sub), "--camera", camera,
               "--scenes", ",".join(map(str, scenes)), "--json"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["splits"] == summary["splits"] and printed["scenes"] == summary["scenes"]


def test_cli_eval_rejects_invalid_edge_submission_unless_allowed(golden_dir, tmp_path):
    from suctionboard.cli import main

    case = next(c for c in CASES if c.name == "edge")
    ds, sub = store.renumbered_view_subset(golden_dir, case, tmp_path / "in")
    scenes, camera = _scenes_and_camera(sub)
    args = ["eval", "--root", str(ds), "--dump", str(sub), "--camera", camera,
            "--scenes", ",".join(map(str, scenes)), "--quiet"]
    assert main(args) == 1
    assert main(args + ["--allow-invalid", "--out", str(tmp_path / "out")]) == 0
    official = golden_dir / case.case / "official" / case.name
    np.testing.assert_allclose(np.load(tmp_path / "out" / "res.npy"),
                               np.load(official / "res.npy")[:, list(case.views)], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- crafted knife edges
#: the crafted one-row views of ``edges-f32`` (PROTOCOL §4.5 step 2 decides them) and similar cases
EDGE_CASES = store.edge_cases()
EDGE_PARAMS = [(c, path) for c in EDGE_CASES for path in PATHS]


@pytest.fixture(scope="module", params=EDGE_PARAMS, ids=[f"{c.id}-{p}" for c, p in EDGE_PARAMS])
def edge_scored(request, golden_dir):
    """The library path on one crafted case: its scene, every view, on one path (compiled or numpy).
    Shaped like :func:`scored` (the CI digest plugin hashes both)."""
    case, path = request.param
    ds = Dataset(golden_dir / case.dataset)
    mode = kernels.disabled() if path == "numpy" else contextlib.nullcontext()
    with open_submission(golden_dir / case.dump) as reader, mode:
        assert (kernels.active() is None) == (path == "numpy"), (path, kernels.active())
        result = score_submission_scene(ds, reader, case.scene, case.camera, keep_nms=True)
    return golden_dir / case.res, ds, [case.scene], case.camera, [result], case


def test_edge_cases_exist():
    assert {c.case for c in EDGE_CASES} >= {"edges-f32"}
    assert len([c for c in EDGE_CASES if c.case == "edges-f32"]) == 3


def test_edge_case_res_equals_official(edge_scored, golden_dir):
    """Each crafted view's decision (the ring point on a bin edge) and every other view of its
    scene: ``res`` as the official one (PROTOCOL §7), the crafted view's precision exactly."""
    res_path, _, _, _, results, case = edge_scored
    expected = np.load(res_path)
    res = results[0].res[None]
    assert res.shape == expected.shape and res.dtype == np.float64
    np.testing.assert_allclose(res, expected, rtol=0, atol=1e-12)
    record = json.loads((golden_dir / case.record).read_text())
    np.testing.assert_array_equal(res[0, record["view"]], expected[0, record["view"]])
    d = next(v for v in results[0].views if v.view == record["view"])
    assert len(d.rows) == 1 and not d.collision[0]
    # the official quality's side of the threshold this case is about (search_record.json)
    for t in record["thresholds"]:
        assert (float(d.quality[0]) >= t) == (record["q_rule"] >= t)
    assert abs(float(d.seal[0]) - record["seal_rule"]) <= 1e-9
    assert abs(float(d.wrench[0]) - record["wrench"]) <= 1e-9


@pytest.mark.parametrize("path", ["compiled", "numpy"])
@pytest.mark.parametrize("case", EDGE_CASES, ids=[c.id for c in EDGE_CASES])
def test_cli_eval_edge_case_equals_official(case, path, golden_dir, tmp_path):
    """The whole CLI (``suctionboard eval … --allow-invalid``) in its own process, with the
    compiled kernels and with ``SUCTIONBOARD_NO_KERNELS=1``: ``res.npy`` as the official one."""
    import os
    import subprocess
    import sys

    if path == "compiled" and not kernels.available():
        pytest.fail("compiled kernels not built")
    env = dict(os.environ)
    env.pop("SUCTIONBOARD_NO_KERNELS", None)
    if path == "numpy":
        env["SUCTIONBOARD_NO_KERNELS"] = "1"
    cli = Path(sys.executable).parent / "suctionboard"
    out = tmp_path / "out"
    subprocess.run([str(cli), "eval", "--root", str(golden_dir / case.dataset), "--dump", str(golden_dir / case.dump),
                    "--camera", case.camera, "--scenes", str(case.scene), "--allow-invalid", "--out", str(out),
                    "--quiet"], env=env, check=True, capture_output=True, timeout=600)
    expected = np.load(golden_dir / case.res)
    got = np.load(out / "res.npy")
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
