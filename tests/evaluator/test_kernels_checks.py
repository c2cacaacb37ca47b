"""The compiled kernels check what they are given (issue 16 item 5).

Every exported function of ``evaluator._kernels`` is called with valid arguments (and gives the
reference answer), then with each array argument in turn made wrong: another dtype (float32 for
float64, int32 for int64, ...), a non-contiguous view, one element short, flattened; and with
out-of-range indices (n, -1) and non-monotone or overrunning offsets. Each bad call must raise a
``ValueError`` whose message names the argument (``"name: ..."`` or ``"(as name)"`` when the
argument set a length another one must share) and must leave the outputs as they were.

The out-of-range cases would read outside the buffers without the checks, so they run in a child
process: a crash there fails the test with the case's name instead of killing the run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable

import numpy as np
import pytest

from evaluator import kernels
from evaluator.fma import fma, fma_emulated
from evaluator.exact import REDUCE_BLOCK, center_of, official_cloud
from evaluator.seal import BIN_EDGES, bin_of

#: checked only when the extension is built (CI builds it: test_kernels_are_built_in_ci)
K = kernels._compiled
needs_kernels = pytest.mark.skipif(K is None, reason="compiled kernels not built")

NBINS = BIN_EDGES.size - 1


# ----------------------------------------------------------------------------- valid calls
def seal_args() -> dict:
    """A 2x2x2 grid of 16 points, two suctions (argument order of seal_profiles)."""
    rng = np.random.default_rng(0)
    dims = np.array([2, 2, 2], dtype=np.int64)
    pts = rng.uniform(0, 0.02, size=(16, 3))
    keys = np.floor(pts / 0.01).astype(np.int64).clip(0, 1)
    lin = (keys[:, 0] * 2 + keys[:, 1]) * 2 + keys[:, 2]
    order = np.argsort(lin, kind="stable")
    offsets = np.searchsorted(lin[order], np.arange(9)).astype(np.int64)
    k = 2
    return dict(
        xyz=np.ascontiguousarray(pts[order].T), offsets=offsets, lo=np.zeros(3), cell=0.01, dims=dims,
        T=np.tile(np.eye(4), (k, 1, 1)), p_cam=np.array([[0.01, 0.01, 0.0], [0.005, 0.01, 0.0]]),
        F=np.tile(np.eye(3), (k, 1, 1)),
        p_obj=np.array([[0.01, 0.01, 0.0], [0.005, 0.01, 0.0]]), u_obj=np.tile([0.0, 0.0, 1.0], (k, 1)),
        edges=BIN_EDGES.copy(), line_params=np.tile([0.012, 0.007, 0.0, 1e-6], (k, 1)),
        params=np.array([0.0, 0.003, 0.01, 0.008, 0.011, 0.0]),
        heights=np.full((k, NBINS), -np.inf), failed=np.zeros(k, dtype=np.uint8),
    )


def _spheres(scene: np.ndarray, order: np.ndarray, clusters: np.ndarray, groups: np.ndarray):
    cs, gs = np.empty((clusters.size - 1, 4)), np.empty((groups.size - 1, 4))
    K.cluster_spheres(scene, order, clusters, groups, cs, gs)
    return cs, gs


def cup_args() -> dict:
    """Two cups, two objects of three scene points each (one cluster each), a 2x2x2 table grid."""
    rng = np.random.default_rng(1)
    k = 2
    scene = rng.uniform(-0.05, 0.05, size=(6, 3)) + [0, 0, 0.5]
    order, clusters, groups = np.arange(6, dtype=np.int64), np.array([0, 3, 6], dtype=np.int64), np.array([0, 1, 2], dtype=np.int64)
    cs, gs = _spheres(scene, order, clusters, groups)
    return dict(
        points=scene[[0, 3]].copy(), R=np.tile(np.eye(3), (k, 1, 1)), centers=scene[[0, 3]] + [0.0, 0.0, -0.02],
        box_lo=np.full((k, 3), -1.0), box_hi=np.full((k, 3), 1.0), scene=scene, order=order, clusters=clusters,
        groups=groups, cluster_spheres=cs, group_spheres=gs,
        table_x=np.array([0.0, 0.01]), table_y=np.array([0.0, 0.01]), table_z=np.array([0.0, 0.01]),
        T_ct=np.eye(4), T_tc=np.eye(4),
        params=np.array([0.05, 0.0, 0.0, 0.01, 0.0, 0.01, 0.01, -0.01, 0.05]),
        collided=np.zeros(k, dtype=np.uint8),
    )


def nearest_args() -> dict:
    rng = np.random.default_rng(2)
    scene = rng.uniform(-1, 1, size=(10, 3))
    order = rng.permutation(10).astype(np.int64)
    clusters, groups = np.array([0, 4, 10], dtype=np.int64), np.array([0, 1, 2], dtype=np.int64)
    cs, gs = _spheres(scene, order, clusters, groups)
    return dict(scene=scene, order=order, clusters=clusters, groups=groups, cluster_spheres=cs, group_spheres=gs,
                queries=rng.uniform(-1, 1, size=(5, 3)), out=np.full(5, -7, dtype=np.int64))


def spheres_args() -> dict:
    rng = np.random.default_rng(6)
    return dict(scene=rng.uniform(-1, 1, size=(10, 3)), order=rng.permutation(10).astype(np.int64),
                clusters=np.array([0, 3, 3, 10], dtype=np.int64), groups=np.array([0, 2, 3], dtype=np.int64),
                cluster_spheres=np.full((3, 4), -7.0), group_spheres=np.full((2, 4), -7.0))


def boxes_args() -> dict:
    rng = np.random.default_rng(7)
    return dict(points=rng.uniform(-1, 1, size=(10, 3)), starts=np.array([0, 4, 4, 10], dtype=np.int64),
                lo=np.full((3, 3), -7.0), hi=np.full((3, 3), -7.0))


def center_args() -> dict:
    rng = np.random.default_rng(3)
    return dict(xyz=rng.uniform(-0.1, 0.1, size=(50, 3)).astype(np.float32), T=np.eye(4), block=REDUCE_BLOCK,
                out=np.full(3, -7.0))


def nms_args() -> dict:
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 0.05, size=(20, 3))
    dirs = np.tile([0.0, 0.0, 1.0], (20, 1))
    return dict(pts=pts, dirs=dirs, cell=0.02, dist=0.02, dot_min=0.5, dot_max=1.5,
                removed=np.full(20, 7, dtype=np.uint8))


def rim_args() -> dict:
    rng = np.random.default_rng(5)
    theta = rng.uniform(-np.pi, np.pi, 30)
    return dict(lx=np.cos(theta), ly=np.sin(theta), edges=BIN_EDGES.copy(), out=np.full(30, -7, dtype=np.int64))


def homo_args() -> dict:
    rng = np.random.default_rng(6)
    h = np.concatenate([rng.uniform(-0.1, 0.1, size=(12, 3)), np.ones((12, 1))], axis=1)
    return dict(h=h, T3=np.ascontiguousarray(rng.normal(size=(4, 3))), out=np.full((12, 3), -7.0))


def fma_args() -> dict:
    rng = np.random.default_rng(8)
    return dict(a=rng.normal(size=9), b=rng.normal(size=9), c=rng.normal(size=9), out=np.full(9, -7.0))


def dot3_args() -> dict:
    rng = np.random.default_rng(10)
    return dict(a=rng.normal(size=(7, 3)), b=rng.normal(size=(7, 3)), out=np.full(7, -7.0))


#: kernel name -> (builder of its arguments in call order, the output arguments)
KERNELS: dict[str, tuple[Callable[[], dict], tuple[str, ...]]] = {
    "seal_profiles": (seal_args, ("heights", "failed")),
    "cup_collisions": (cup_args, ("collided",)),
    "nearest_points": (nearest_args, ("out",)),
    "center_f32": (center_args, ("out",)),
    "nms_greedy": (nms_args, ("removed",)),
    "rim_bins": (rim_args, ("out",)),
    "cluster_spheres": (spheres_args, ("cluster_spheres", "group_spheres")),
    "segment_boxes": (boxes_args, ("lo", "hi")),
    "homo_product": (homo_args, ("out",)),
    "fma_arrays": (fma_args, ("out",)),
    "dot3_rows": (dot3_args, ("out",)),
}


def call(name: str, args: dict) -> None:
    getattr(K, name)(*args.values())


@needs_kernels
def test_every_exported_kernel_is_covered():
    """A new kernel must get its checks tested here too."""
    exported = {n for n in dir(K) if not n.startswith("_") and callable(getattr(K, n))}
    assert exported == set(KERNELS)


@needs_kernels
def test_valid_calls_give_the_reference_answers():
    """The builders are valid calls (so each failure below is the mutation's), with right answers."""
    a = nearest_args()
    call("nearest_points", a)
    d = np.sqrt(((a["scene"][None, :, :] - a["queries"][:, None, :]) ** 2).sum(-1))
    np.testing.assert_array_equal(a["out"], d.argmin(axis=1))

    a = rim_args()
    call("rim_bins", a)
    np.testing.assert_array_equal(a["out"], bin_of(np.arctan2(a["ly"], a["lx"])))

    a = nms_args()
    call("nms_greedy", a)
    removed = np.zeros(20, dtype=bool)  # the greedy rule, literally
    for i in range(20):
        if removed[i]:
            continue
        for j in range(i + 1, 20):
            t = np.sqrt(((a["pts"][i] - a["pts"][j]) ** 2).sum())
            if t < a["dist"] and a["dot_min"] <= a["dirs"][i] @ a["dirs"][j] <= a["dot_max"]:
                removed[j] = True
    assert removed.any() and not removed.all()
    np.testing.assert_array_equal(a["removed"].astype(bool), removed)

    a = center_args()
    call("center_f32", a)
    with kernels.disabled():
        expected = center_of(official_cloud(a["xyz"], np.eye(4, dtype=np.float32)))
    np.testing.assert_array_equal(a["out"].astype(np.float32), expected)

    a = seal_args()
    call("seal_profiles", a)
    assert np.isfinite(a["heights"]).any() or a["failed"].any()
    a = cup_args()
    call("cup_collisions", a)
    assert a["collided"].tolist() == [1, 1]  # each cup's own point lies inside it

    a = spheres_args()
    call("cluster_spheres", a)
    pts = a["scene"][a["order"]]
    for c, (i, j) in enumerate(zip(a["clusters"][:-1], a["clusters"][1:])):  # each sphere holds its points
        if j > i:
            assert (np.linalg.norm(pts[i:j] - a["cluster_spheres"][c, :3], axis=1) <= a["cluster_spheres"][c, 3]).all()
    for g, (i, j) in enumerate(zip(a["groups"][:-1], a["groups"][1:])):
        held = pts[a["clusters"][i] : a["clusters"][j]]
        assert (np.linalg.norm(held - a["group_spheres"][g, :3], axis=1) <= a["group_spheres"][g, 3]).all()
    assert np.isnan(a["cluster_spheres"][1, :3]).all()  # the empty cluster

    a = homo_args()
    call("homo_product", a)  # the FMA chain over the four terms, written out (evaluator.fma)
    want = a["h"][:, 0:1] * a["T3"][0]
    for k in range(1, 4):
        want = fma(a["h"][:, k : k + 1], a["T3"][k], want)
    np.testing.assert_array_equal(a["out"], want)

    a = dot3_args()
    call("dot3_rows", a)
    x, y = a["a"], a["b"]
    np.testing.assert_array_equal(a["out"], fma_emulated(x[:, 2], y[:, 2], fma_emulated(x[:, 1], y[:, 1], x[:, 0] * y[:, 0])))

    a = fma_args()
    call("fma_arrays", a)
    np.testing.assert_array_equal(a["out"], fma_emulated(a["a"], a["b"], a["c"]))

    a = boxes_args()
    call("segment_boxes", a)
    p = a["points"]
    np.testing.assert_array_equal(a["lo"][[0, 2]], [p[:4].min(axis=0), p[4:].min(axis=0)])
    np.testing.assert_array_equal(a["hi"][[0, 2]], [p[:4].max(axis=0), p[4:].max(axis=0)])
    assert (a["lo"][1] == np.inf).all() and (a["hi"][1] == -np.inf).all()  # the empty segment
    a = boxes_args()
    a["points"][5, 1] = np.nan
    call("segment_boxes", a)
    assert np.isnan(a["lo"][2, 1]) and np.isnan(a["hi"][2, 1]) and not np.isnan(a["lo"][2, [0, 2]]).any()


# ----------------------------------------------------------------------------- bad buffers
_WRONG_DTYPE = {np.dtype(np.float64): np.float32, np.dtype(np.float32): np.float64,
                np.dtype(np.int64): np.int32, np.dtype(np.uint8): np.bool_}


def _wrong_dtype(a: np.ndarray) -> np.ndarray:
    return a.astype(_WRONG_DTYPE[a.dtype])


def _non_contiguous(a: np.ndarray) -> np.ndarray:
    out = np.repeat(a, 2, axis=-1)[..., ::2]
    assert not out.flags.c_contiguous and out.shape == a.shape
    return out


def _short(a: np.ndarray) -> np.ndarray:
    return a[:-1].copy()


def _flat(a: np.ndarray) -> np.ndarray:
    return a.ravel().copy()


def _big_endian(a: np.ndarray) -> np.ndarray:
    return a.astype(a.dtype.newbyteorder(">"))


MUTATIONS = {"dtype": _wrong_dtype, "non_contiguous": _non_contiguous, "short": _short, "flat": _flat,
             "byte_order": _big_endian}


def _cases() -> list[tuple[str, str, str]]:
    out = []
    for kname, (build, _) in KERNELS.items():
        for arg, value in build().items():
            if not isinstance(value, np.ndarray):
                continue
            for mname in MUTATIONS:
                if mname == "flat" and value.ndim == 1:
                    continue
                if mname == "byte_order" and value.dtype.itemsize == 1:
                    continue
                if (kname, arg, mname) == ("center_f32", "xyz", "short"):
                    continue  # any number of points is valid (see INDEX_CASES for a wrong width)
                if kname == "cup_collisions" and arg in ("table_x", "table_y", "table_z") and mname == "short":
                    continue  # the axes set the grid's shape: any length is valid
                out.append((kname, arg, mname))
    return out


def assert_names(err: ValueError, arg: str) -> None:
    msg = str(err)
    assert msg.startswith(f"{arg}:") or f"(as {arg})" in msg, msg


@needs_kernels
@pytest.mark.parametrize("kname,arg,mutation", _cases())
def test_bad_buffer_raises_value_error_naming_it(kname, arg, mutation):
    build, outputs = KERNELS[kname]
    args = build()
    args[arg] = MUTATIONS[mutation](args[arg])
    before = {o: args[o].copy() for o in outputs}
    with pytest.raises(ValueError) as err:
        call(kname, args)
    assert_names(err.value, arg)
    for o in outputs:  # nothing written before the checks passed
        np.testing.assert_array_equal(args[o], before[o])


@needs_kernels
@pytest.mark.parametrize("kname", sorted(KERNELS))
def test_read_only_output_is_refused(kname):
    build, outputs = KERNELS[kname]
    args = build()
    args[outputs[0]].setflags(write=False)
    with pytest.raises(ValueError) as err:
        call(kname, args)
    assert_names(err.value, outputs[0])


@needs_kernels
@pytest.mark.parametrize("kname", sorted(KERNELS))
def test_a_list_is_refused(kname):
    build, _ = KERNELS[kname]
    args = build()
    first = next(iter(args))
    args[first] = args[first].tolist()
    with pytest.raises(ValueError) as err:
        call(kname, args)
    assert_names(err.value, first)


# ----------------------------------------------------------------------------- bad indices/values
def _set(arg: str, pos: int, value) -> Callable[[dict], None]:
    def apply(a: dict) -> None:
        a[arg] = a[arg].copy()
        a[arg].reshape(-1)[pos] = value
    return apply


def _put(arg: str, value) -> Callable[[dict], None]:
    def apply(a: dict) -> None:
        a[arg] = value
    return apply


#: (kernel, the argument the error must name, case name, mutation) — these would index outside
#: the buffers (or loop on a wrong grid) without the checks
INDEX_CASES: list[tuple[str, str, str, Callable[[dict], None]]] = [
    ("nearest_points", "order", "index_n", _set("order", 3, 10)),
    ("nearest_points", "order", "index_minus_1", _set("order", 0, -1)),
    ("nearest_points", "order", "index_huge", _set("order", 9, 2**62)),
    ("nearest_points", "clusters", "not_monotone", _put("clusters", np.array([0, 6, 4, 10], dtype=np.int64))),
    ("nearest_points", "clusters", "past_the_end", _put("clusters", np.array([0, 4, 11], dtype=np.int64))),
    ("nearest_points", "clusters", "short_of_the_end", _put("clusters", np.array([0, 4, 9], dtype=np.int64))),
    ("nearest_points", "clusters", "negative_start", _put("clusters", np.array([-1, 4, 10], dtype=np.int64))),
    ("nearest_points", "clusters", "no_cluster", _put("clusters", np.array([0], dtype=np.int64))),
    ("seal_profiles", "offsets", "not_monotone", _set("offsets", 4, -1)),
    ("seal_profiles", "line_params", "nan_radius", _set("line_params", 0, float("nan"))),
    ("seal_profiles", "line_params", "infinite_margin", _set("line_params", 7, float("inf"))),
    ("seal_profiles", "offsets", "past_the_end", _set("offsets", 8, 17)),
    ("seal_profiles", "offsets", "huge", _set("offsets", 8, 2**62)),
    ("seal_profiles", "offsets", "negative_start", _set("offsets", 0, -1)),
    ("seal_profiles", "dims", "negative", _set("dims", 1, -2)),
    ("seal_profiles", "dims", "overflow", _put("dims", np.array([2**40, 2**40, 2], dtype=np.int64))),
    ("seal_profiles", "offsets", "dims_larger_than_grid", _put("dims", np.array([2, 2, 3], dtype=np.int64))),
    ("seal_profiles", "cell", "cell_zero", _put("cell", 0.0)),
    ("seal_profiles", "cell", "cell_nan", _put("cell", float("nan"))),
    ("nearest_points", "groups", "not_monotone", _put("groups", np.array([0, 2, 1, 2], dtype=np.int64))),
    ("nearest_points", "groups", "past_the_end", _put("groups", np.array([0, 1, 3], dtype=np.int64))),
    ("nearest_points", "groups", "no_group", _put("groups", np.array([0], dtype=np.int64))),
    ("cup_collisions", "order", "index_n", _set("order", 2, 6)),
    ("cup_collisions", "order", "index_minus_1", _set("order", 0, -1)),
    ("cup_collisions", "clusters", "not_monotone", _put("clusters", np.array([0, 7, 6], dtype=np.int64))),
    ("cup_collisions", "clusters", "past_the_end", _put("clusters", np.array([0, 3, 9], dtype=np.int64))),
    ("cup_collisions", "clusters", "negative_start", _put("clusters", np.array([-3, 3, 6], dtype=np.int64))),
    ("cup_collisions", "groups", "past_the_end", _put("groups", np.array([0, 1, 3], dtype=np.int64))),
    ("cup_collisions", "groups", "negative_start", _put("groups", np.array([-1, 1, 2], dtype=np.int64))),
    ("cluster_spheres", "order", "index_n", _set("order", 4, 10)),
    ("cluster_spheres", "order", "index_minus_1", _set("order", 0, -1)),
    ("cluster_spheres", "clusters", "not_monotone", _put("clusters", np.array([0, 5, 3, 10], dtype=np.int64))),
    ("cluster_spheres", "clusters", "past_the_end", _put("clusters", np.array([0, 3, 3, 11], dtype=np.int64))),
    ("cluster_spheres", "groups", "past_the_end", _put("groups", np.array([0, 2, 4], dtype=np.int64))),
    ("cluster_spheres", "groups", "not_monotone", _put("groups", np.array([0, 4, 3], dtype=np.int64))),
    ("segment_boxes", "starts", "not_monotone", _put("starts", np.array([0, 5, 4, 10], dtype=np.int64))),
    ("segment_boxes", "starts", "past_the_end", _put("starts", np.array([0, 4, 4, 11], dtype=np.int64))),
    ("segment_boxes", "starts", "negative_start", _put("starts", np.array([-1, 4, 4, 10], dtype=np.int64))),
    ("cup_collisions", "params", "step_zero", _set("params", 3, 0.0)),
    ("cup_collisions", "params", "step_nan", _set("params", 3, float("nan"))),
    ("nms_greedy", "cell", "cell_below_dist", _put("cell", 0.01)),
    ("nms_greedy", "cell", "cell_zero", _put("cell", 0.0)),
    ("nms_greedy", "pts", "nan_point", _set("pts", 5, float("nan"))),
    ("center_f32", "block", "block_zero", _put("block", 0)),
    ("center_f32", "xyz", "four_columns", _put("xyz", np.zeros((50, 4), dtype=np.float32))),
]


def run_index_case(i: int) -> str:
    """Run INDEX_CASES[i]; return the ValueError's message ("" when nothing was raised)."""
    kname, _, _, mutate = INDEX_CASES[i]
    build, outputs = KERNELS[kname]
    args = build()
    mutate(args)
    before = {o: args[o].copy() for o in outputs}
    try:
        call(kname, args)
    except ValueError as err:
        for o in outputs:
            if not np.array_equal(args[o], before[o]):
                return f"output {o} written"
        return str(err)
    return ""


_CHILD = """
import json, sys
from tests.evaluator.test_kernels_checks import INDEX_CASES, run_index_case
for i in range(len(INDEX_CASES)):
    print(json.dumps([i, run_index_case(i)]), flush=True)
"""


@pytest.fixture(scope="module")
def index_results() -> dict[int, str]:
    """All INDEX_CASES, in one child process (a crash names the case that caused it)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, cwd=root, timeout=120)
    results = dict(json.loads(line) for line in proc.stdout.splitlines() if line.startswith("["))
    if proc.returncode != 0:
        crashed = INDEX_CASES[len(results)][:3] if len(results) < len(INDEX_CASES) else None
        pytest.fail(f"child exited with {proc.returncode} at case {crashed}: {proc.stderr[-2000:]}")
    return {int(k): v for k, v in results.items()}


@needs_kernels
@pytest.mark.parametrize("i", range(len(INDEX_CASES)), ids=[f"{c[0]}-{c[2]}" for c in INDEX_CASES])
def test_out_of_range_index_or_offset_raises_value_error(index_results, i):
    kname, arg, case, _ = INDEX_CASES[i]
    msg = index_results[i]
    assert msg, f"{kname} accepted {case}"
    assert msg.startswith(f"{arg}:") or f"(as {arg})" in msg, msg
