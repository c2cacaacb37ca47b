"""Aggregation of precision@k results (PROTOCOL.md §5), bootstrap intervals, paired comparison,
the ``compare`` command, and one small end-to-end ``evaluate`` / ``eval`` run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluator import protocol as P
from evaluator.aggregate import bootstrap_ci, metrics, paired_difference
from evaluator.dataset import Dataset, Manifest
from evaluator.evaluate import evaluate
from evaluator.results import build_results
from evaluator.scene import score_scene
from evaluator.submission import view_member
from suctionboard.cli import main
from tests.evaluator import helpers as H
from tests.fixtures.results_schema import assert_valid_results


def _structured(shape=(2, 3)) -> np.ndarray:
    """res[..., k, t] = (t+1)/10 for k ≥ 1 and 1.0 at k = 0 (top-1)."""
    res = np.zeros(shape + (50, 4))
    res[...] = np.array([0.1, 0.2, 0.3, 0.4])
    res[..., 0, :] = 1.0
    return res


def _random_res(S=8, V=4, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # realistic shape: P@k non-increasing-ish, per-scene difficulty
    base = rng.uniform(0.05, 0.9, size=(S, 1, 1, 1))
    thr = np.array([1.0, 0.8, 0.6, 0.3])
    return np.clip(base * thr + rng.normal(scale=0.05, size=(S, V, 50, 4)), 0, 1)


def test_metrics_on_hand_made_array():
    m = metrics(_structured())
    assert list(m) == list(P.METRIC_NAMES)
    assert all(isinstance(v, float) for v in m.values())
    for ti, t in enumerate(P.THRESHOLDS):
        assert m[f"AP_{t}"] == pytest.approx((49 * (ti + 1) / 10 + 1) / 50, abs=1e-15)
        assert m[f"AP_top1_{t}"] == 1.0
    assert m["AP"] == pytest.approx((49 * 0.25 + 1) / 50, abs=1e-15)
    assert m["AP_top1"] == 1.0
    # the same numbers for one view, for (V,50,4) and for the stack
    for sub in (_structured()[0, 0], _structured()[0]):
        assert metrics(sub) == pytest.approx(m, abs=1e-15)


def test_metrics_is_a_plain_mean_over_views_and_k():
    res = _random_res(3, 5, seed=1)
    m = metrics(res)
    assert m["AP"] == pytest.approx(res.mean(), abs=1e-15)
    assert m["AP_0.8"] == pytest.approx(res[..., 3].mean(), abs=1e-15)
    assert m["AP_top1_0.4"] == pytest.approx(res[..., 0, 1].mean(), abs=1e-15)
    assert m["AP_top1"] == pytest.approx(res[..., 0, :].mean(), abs=1e-15)
    assert all(np.isnan(v) for v in metrics(np.zeros((0, 50, 4))).values())


def test_build_results_splits_official_ranges():
    res = _random_res(5, 2, seed=2)
    ids = [100, 129, 130, 170, 12]
    r = build_results(res, ids, n_boot=0)
    assert list(r.splits) == ["all", "test_seen", "test_similar", "test_novel", "train"]
    assert r.splits["test_seen"].metrics == metrics(res[[0, 1]])
    assert r.splits["test_similar"].metrics == metrics(res[[2]])
    assert r.splits["test_novel"].metrics == metrics(res[[3]])
    assert r.splits["train"].metrics == metrics(res[[4]])
    assert r.splits["all"].metrics == metrics(res)
    assert [r.splits[k].n_scenes for k in r.splits] == [5, 2, 1, 1, 1]
    assert all(v.ci is None for v in r.splits.values())  # no bootstrap asked for
    np.testing.assert_allclose(r.splits["test_seen"].curve, res[[0, 1]].mean(axis=(0, 1)), rtol=0, atol=1e-15)
    assert [s.scene_id for s in r.scenes] == ids and [s.split for s in r.scenes][2] == "test_similar"
    assert r.scenes[2].metrics == metrics(res[2])
    official = r.to_official()
    assert list(official["per_scene"]) == ["100", "129", "130", "170", "12"]
    assert official["overall"] == metrics(res) and list(official["per_split"])[0] == "test_seen"
    json.loads(r.to_json())


def test_build_results_uses_the_manifest_splits_and_sums_failures():
    res = _random_res(3, 2, seed=3)
    man = Manifest(splits={"train": [], "test_seen": [100], "test_similar": [], "test_novel": [101, 102]})
    fails = {100: {"failures": {"collided": 1}}, 101: {"failures": {"collided": 2, "success": 5}},
             102: {"failures": {"success": 1}}}
    r = build_results(res, [100, 101, 102], man, n_boot=20, breakdowns=fails)
    assert list(r.splits) == ["all", "test_seen", "test_novel"]
    assert r.splits["test_novel"].metrics == metrics(res[[1, 2]])
    assert r.splits["test_novel"].failures == {"collided": 2, "success": 6}
    assert r.splits["all"].failures == {"collided": 3, "success": 6}
    assert r.splits["test_novel"].ci == bootstrap_ci(res[[1, 2]], n_boot=20, seed=0)
    assert r.scenes[1].failures == {"collided": 2, "success": 5}


def test_results_write_null_for_undefined_metrics_and_reject_wrong_names():
    from pydantic import ValidationError

    from evaluator.results import Results

    r = build_results(np.zeros((0, 0, 50, 4)), [], n_boot=0)
    text = r.to_json()
    assert "NaN" not in text and json.loads(text)["splits"]["all"]["metrics"]["AP"] is None
    good = {"metrics": dict.fromkeys(P.METRIC_NAMES, 0.5), "n_scenes": 1}
    Results.model_validate({"splits": {"all": good}})
    with pytest.raises(ValidationError, match="exactly the names"):
        Results.model_validate({"splits": {"all": {**good, "metrics": {"AP": 0.5}}}})
    with pytest.raises(ValidationError):
        Results.model_validate({"splits": {"all": {**good, "extra": 1}}})


def test_bootstrap_ci_reproducible_and_contains_estimate():
    res = _random_res(8, 3, seed=4)
    a = bootstrap_ci(res, n_boot=300, seed=7)
    b = bootstrap_ci(res, n_boot=300, seed=7)
    c = bootstrap_ci(res, n_boot=300, seed=8)
    assert a == b and a != c
    assert list(a) == list(P.METRIC_NAMES)
    est = metrics(res)
    for name, (lo, hi) in a.items():
        assert lo < est[name] < hi, name
        assert hi - lo < 0.5
    # a wider level gives a wider interval
    w = bootstrap_ci(res, n_boot=300, seed=7, alpha=0.01)
    assert w["AP"][0] <= a["AP"][0] and w["AP"][1] >= a["AP"][1]


def test_bootstrap_ci_collapses_for_one_scene_and_identical_scenes():
    res = _random_res(1, 4, seed=5)
    est = metrics(res)
    ci = bootstrap_ci(res, n_boot=100)
    for name in P.METRIC_NAMES:
        assert ci[name][0] == pytest.approx(est[name], abs=1e-15)
        assert ci[name][1] == pytest.approx(est[name], abs=1e-15)
    same = np.repeat(res, 4, axis=0)
    ci = bootstrap_ci(same, n_boot=100)
    assert ci["AP"] == pytest.approx([est["AP"], est["AP"]], abs=1e-12)
    assert all(np.isnan(v).all() for v in bootstrap_ci(np.zeros((0, 2, 50, 4))).values())


def test_paired_difference_of_a_with_itself_is_zero():
    a = _random_res(6, 3, seed=6)
    d = paired_difference(a, a.copy(), n_boot=200)
    assert list(d) == list(P.METRIC_NAMES)
    for name, v in d.items():
        assert v["delta"] == 0.0 and v["ci"] == [0.0, 0.0] and v["p_A_better"] == 0.0
        assert v["A"] == v["B"] == metrics(a)[name]


def test_paired_difference_constant_shift():
    b = _random_res(6, 3, seed=7) * 0.5
    a = b + 0.1
    d = paired_difference(a, b, n_boot=200, seed=1)
    for name, v in d.items():
        assert v["delta"] == pytest.approx(0.1, abs=1e-12)
        assert v["ci"] == pytest.approx([0.1, 0.1], abs=1e-12)
        assert v["p_A_better"] == 1.0
    assert paired_difference(a, b, n_boot=200, seed=1) == d
    rev = paired_difference(b, a, n_boot=200, seed=1)
    assert rev["AP"]["delta"] == pytest.approx(-0.1, abs=1e-12) and rev["AP"]["p_A_better"] == 0.0


def test_paired_difference_shape_mismatch_raises():
    with pytest.raises(ValueError, match="shapes differ"):
        paired_difference(_random_res(3, 2), _random_res(4, 2))
    with pytest.raises(ValueError):
        paired_difference(_random_res(3, 2), _random_res(3, 3))


# --------------------------------------------------------------------------- compare CLI
def test_cli_compare(tmp_path, capsys):
    b = _random_res(5, 2, seed=8) * 0.5
    a = b + 0.05
    (tmp_path / "A").mkdir()
    np.save(tmp_path / "A" / "res.npy", a)
    np.save(tmp_path / "b.npy", b)
    args = ["compare", str(tmp_path / "A"), str(tmp_path / "b.npy"), "--n-boot", "200", "--seed", "3"]
    assert main(args + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out == json.loads(json.dumps(paired_difference(a, b, n_boot=200, seed=3)))
    assert out["AP"]["delta"] == pytest.approx(0.05, abs=1e-12)
    assert main(args) == 0
    text = capsys.readouterr().out
    for name in P.METRIC_NAMES:
        assert name in text
    assert "+5.00" in text  # ΔAP in percent
    np.save(tmp_path / "c.npy", _random_res(4, 2))
    assert main(["compare", str(tmp_path / "b.npy"), str(tmp_path / "c.npy")]) == 2
    assert "shapes differ" in capsys.readouterr().err


# --------------------------------------------------------------------------- end to end on a written dataset
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    data = root / "data"
    info = H.write_tiny_dataset(data, views=2, scenes=(100, 160))
    ds = Dataset(data)
    views = {}
    for s in (100, 160):
        gt = ds.load_scene(s, "realsense")
        for v in range(2):
            pts, dirs = [], []
            for o in range(2):  # a few suctions on each object's top face, pointing up
                top = info["shapes"][o].dense[:, 2].max()
                for x in (-0.012, 0.0, 0.012):
                    p, d = H.surface_suction(gt, o, (x, 0.004 * v, top), (0.0, 0.0, 1.0), view=v)
                    pts.append(p)
                    dirs.append(d)
            n = len(pts)
            views[(s, v)] = H.rows(np.random.default_rng(s + v).permutation(n) / n, dirs, pts)
    dump = H.write_submission(root / "dump", views)
    return data, dump, views


def test_evaluate_matches_score_scene_and_summary(tiny):
    data, dump, views = tiny
    ev = evaluate(data, dump, "realsense", n_boot=100)
    assert ev.scene_ids == [100, 160] and ev.res.shape == (2, 2, 50, 4)
    ds = Dataset(data)
    for i, s in enumerate((100, 160)):
        ref = score_scene(ds.load_scene(s, "realsense"), {v: views[(s, v)] for v in range(2)}).res
        np.testing.assert_array_equal(ev.res[i], ref)
    assert ev.res[:, :, 0, 0].max() > 0  # some suction succeeds
    assert ev.results.splits["all"].metrics == metrics(ev.res)
    assert set(ev.results.splits) == {"all", "test_seen", "test_novel"}
    assert ev.results.splits["test_novel"].metrics == metrics(ev.res[[1]])
    assert all(v.ci is not None and set(v.ci) == set(P.METRIC_NAMES) for v in ev.results.splits.values())
    assert ev.results.protocol_id == P.PROTOCOL_ID and ev.results.camera == "realsense"
    assert ev.summary == json.loads(ev.results.to_json())
    assert sum(ev.results.splits["all"].failures.values()) == 2 * 2 * P.TOP_K  # every top-50 slot of 2x2 views


def test_cli_eval_then_compare(tiny, tmp_path, capsys):
    data, dump, _ = tiny
    out = tmp_path / "out"
    rc = main(["eval", "--root", str(data), "--dump", str(dump), "--camera", "realsense", "--out", str(out), "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "all" in text and "test_novel" in text
    res = np.load(out / "res.npy")
    assert res.shape == (2, 2, 50, 4)
    text = (out / "summary.json").read_text()
    summary = json.loads(text, parse_constant=lambda c: pytest.fail(f"summary.json holds {c}: not strict JSON"))
    assert_valid_results(summary)  # the same schema as the API's results
    assert summary["splits"]["all"]["metrics"] == pytest.approx(metrics(res), abs=1e-15)
    assert main(["compare", str(out), str(out / "res.npy"), "--json", "--n-boot", "50"]) == 0
    cmp = json.loads(capsys.readouterr().out)
    assert all(v["delta"] == 0.0 for v in cmp.values())
    # an invalid dump is refused unless --allow-invalid
    bad = tmp_path / "bad"
    H.save_member(bad, view_member(100, "realsense", 0), H.valid_rows(3))
    assert main(["eval", "--root", str(data), "--dump", str(bad), "--camera", "realsense", "--quiet"]) == 1
    assert "missing" in capsys.readouterr().err
