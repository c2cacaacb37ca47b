"""The object catalogue: 75 objects in three pools, like SuctionNet's seen / similar / novel.

Meshes come from ``pybullet_data`` (zlib licence; loaded at generation time, never copied into the
repository) and from the procedural builders in :mod:`evaluator.synth.shapes`. The catalogue is fixed
(independent of the dataset seed): object ``NNN`` is the same shape in every generated benchmark.
Sizes are real sizes in metres (largest extent 4-20 cm).
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from evaluator.synth import shapes
from evaluator.synth.mesh import Mesh, centered, clean, read_obj, surface_area

CATALOGUE_VERSION = 1
POOLS: tuple[str, ...] = ("seen", "similar", "novel")
#: surface-area cap (m^2) so dense clouds stay ~<250k points
MAX_AREA = 0.034
MIN_EXTENT = 0.04
MAX_EXTENT = 0.20


@dataclass(frozen=True)
class ObjectSpec:
    """One catalogue entry. ``build(rng)`` returns the mesh before centring/rescaling."""

    name: str
    pool: str
    kind: str  # "pybullet" or "procedural"
    size: float | tuple[float, float, float] | None  # target largest extent (m) or per-axis extents; None = as built
    build: Callable[[np.random.Generator], Mesh]
    convex_parts: bool = False  # made of overlapping convex pieces: drop dense points inside other pieces


def _pb(rel: str) -> Callable[[np.random.Generator], Mesh]:
    def build(_rng: np.random.Generator) -> Mesh:
        import pybullet_data

        return read_obj(os.path.join(pybullet_data.getDataPath(), rel))

    build.__name__ = f"pybullet:{rel}"
    return build


def _proc(fn: Callable[..., Mesh], *args, **kwargs) -> Callable[[np.random.Generator], Mesh]:
    needs_rng = "rng" in inspect.signature(fn).parameters

    def build(rng: np.random.Generator) -> Mesh:
        return fn(*args, rng=rng, **kwargs) if needs_rng else fn(*args, **kwargs)

    return build


def random_urdf_valid(index: int) -> bool:
    """Whether ``random_urdfs/NNN/NNN.obj`` exists and has only finite vertices (one is all-NaN)."""
    import pybullet_data

    path = os.path.join(pybullet_data.getDataPath(), "random_urdfs", f"{index:03d}", f"{index:03d}.obj")
    if not os.path.isfile(path):
        return False
    mesh = read_obj(path)
    return len(mesh.vertices) > 0 and bool(np.isfinite(mesh.vertices).all())


def _random_urdfs(start: int, count: int) -> list[int]:
    found, i = [], start
    while len(found) < count and i < 1000:
        if random_urdf_valid(i):
            found.append(i)
        i += 1
    return found


def _specs() -> list[ObjectSpec]:
    S, P = "seen", "procedural"
    specs: list[ObjectSpec] = [
        # --- seen: household meshes -------------------------------------------------------------
        ObjectSpec("duck", S, "pybullet", 0.11, _pb("duck.obj")),
        ObjectSpec("bunny", S, "pybullet", 0.11, _pb("bunny.obj")),
        ObjectSpec("teddy", S, "pybullet", 0.13, _pb("teddy2_VHACD_CHs.obj"), convex_parts=True),
        ObjectSpec("torus", S, "pybullet", 0.10, _pb("torus/torus_textured.obj")),
        ObjectSpec("soccerball", S, "pybullet", 0.08, _pb("soccerball.obj")),
        ObjectSpec("lego", S, "pybullet", 0.09, _pb("lego/lego.obj")),
        ObjectSpec("jenga", S, "pybullet", (0.12, 0.04, 0.025), _pb("jenga/jenga.obj")),
        ObjectSpec("domino", S, "pybullet", 0.08, _pb("domino/domino.obj")),
        ObjectSpec("mug", S, "pybullet", 0.10, _pb("objects/mug.obj")),
        ObjectSpec("toy_cylinder", S, "pybullet", 0.09, _pb("toys/cylinder.obj")),
        ObjectSpec("toy_cube", S, "pybullet", 0.07, _pb("toys/cube.obj")),
        ObjectSpec("traffic_cone", S, "pybullet", 0.10, _pb("racecar/meshes/cone.obj")),
        # --- seen: procedural household shapes -----------------------------------------------------
        ObjectSpec("cereal_box", S, P, None, _proc(shapes.box, (0.10, 0.07, 0.05))),
        ObjectSpec("cube_box", S, P, None, _proc(shapes.box, (0.07, 0.07, 0.07))),
        ObjectSpec("tea_box", S, P, None, _proc(shapes.box, (0.12, 0.05, 0.04))),
        ObjectSpec("soap_box", S, P, None, _proc(shapes.box, (0.06, 0.04, 0.03))),
        ObjectSpec("can", S, P, None, _proc(shapes.cylinder, 0.03, 0.10)),
        ObjectSpec("tuna_can", S, P, None, _proc(shapes.cylinder, 0.04, 0.05)),
        ObjectSpec("tall_can", S, P, None, _proc(shapes.cylinder, 0.025, 0.12)),
        ObjectSpec("water_bottle", S, P, None, _proc(shapes.bottle, 0.03, 0.012, 0.16)),
        ObjectSpec("shampoo_bottle", S, P, None, _proc(shapes.bottle, 0.035, 0.015, 0.14, shoulder=0.6)),
        ObjectSpec("sauce_bottle", S, P, None, _proc(shapes.bottle, 0.025, 0.01, 0.12)),
        ObjectSpec("cone", S, P, None, _proc(shapes.cone, 0.035, 0.09, top_radius=0.012)),
        ObjectSpec("pill_capsule", S, P, None, _proc(shapes.capsule, 0.025, 0.07)),
        ObjectSpec("marker_capsule", S, P, None, _proc(shapes.capsule, 0.018, 0.10)),
        ObjectSpec("pebble", S, P, None, _proc(shapes.blob, 0.035, amplitude=0.08, max_order=2)),
        ObjectSpec("orange", S, P, None, _proc(shapes.blob, 0.037, amplitude=0.03, max_order=2)),
        ObjectSpec("phone_box", S, P, None, _proc(shapes.box, (0.12, 0.07, 0.02))),
        ObjectSpec("jar", S, P, None, _proc(shapes.cylinder, 0.035, 0.08)),
        ObjectSpec("lotion_bottle", S, P, None, _proc(shapes.bottle, 0.033, 0.014, 0.13, shoulder=0.8)),
    ]
    specs += [ObjectSpec(f"random_{i:03d}", S, "pybullet", 0.11 + 0.005 * (k % 6),
                         _pb(f"random_urdfs/{i:03d}/{i:03d}.obj")) for k, i in enumerate(_random_urdfs(0, 8))]
    M = "similar"
    specs += [
        # --- similar: shape variants of the seen objects ------------------------------------------
        ObjectSpec("duck_long", M, "pybullet", (0.13, 0.10, 0.09), _pb("duck.obj")),
        ObjectSpec("bunny_wide", M, "pybullet", (0.10, 0.13, 0.13), _pb("bunny.obj")),
        ObjectSpec("teddy_small", M, "pybullet", 0.11, _pb("teddy2_VHACD_CHs.obj"), convex_parts=True),
        ObjectSpec("ball_oval", M, "pybullet", (0.085, 0.085, 0.07), _pb("soccerball.obj")),
        ObjectSpec("lego_long", M, "pybullet", (0.11, 0.08, 0.09), _pb("lego/lego.obj")),
        ObjectSpec("jenga_big", M, "pybullet", (0.14, 0.045, 0.03), _pb("jenga/jenga.obj")),
        ObjectSpec("biscuit_box", M, P, None, _proc(shapes.box, (0.11, 0.08, 0.045))),
        ObjectSpec("spice_box", M, P, None, _proc(shapes.box, (0.13, 0.045, 0.04))),
        ObjectSpec("soup_can", M, P, None, _proc(shapes.cylinder, 0.032, 0.09)),
        ObjectSpec("slim_can", M, P, None, _proc(shapes.cylinder, 0.028, 0.13)),
        ObjectSpec("juice_bottle", M, P, None, _proc(shapes.bottle, 0.032, 0.013, 0.15, shoulder=0.65)),
        ObjectSpec("oil_bottle", M, P, None, _proc(shapes.bottle, 0.027, 0.011, 0.13, shoulder=0.75)),
        ObjectSpec("wide_cone", M, P, None, _proc(shapes.cone, 0.04, 0.08, top_radius=0.015)),
        ObjectSpec("fat_capsule", M, P, None, _proc(shapes.capsule, 0.027, 0.08)),
        ObjectSpec("pebble_flat", M, P, None, _proc(shapes.blob, 0.038, amplitude=0.1, max_order=2, squash=(1, 1, 0.8))),
    ]
    specs += [ObjectSpec(f"random_{i:03d}", M, "pybullet", 0.115 + 0.005 * (k % 6),
                         _pb(f"random_urdfs/{i:03d}/{i:03d}.obj")) for k, i in enumerate(_random_urdfs(100, 4))]
    N = "novel"
    specs += [
        # --- novel: thin, curved, small, porous ----------------------------------------------------
        ObjectSpec("thin_rod", N, P, None, _proc(shapes.cylinder, 0.005, 0.15, segments=32)),
        ObjectSpec("dowel", N, P, None, _proc(shapes.cylinder, 0.007, 0.12, segments=32)),
        ObjectSpec("pencil", N, P, None, _proc(shapes.star_prism, 0.006, 0.16, 6, 0.12)),
        ObjectSpec("thin_tube", N, P, None, _proc(shapes.capsule, 0.008, 0.10, segments=32)),
        ObjectSpec("card", N, P, None, _proc(shapes.box, (0.09, 0.055, 0.002))),
        ObjectSpec("sponge_block", N, P, None, _proc(shapes.perforate_box, (0.08, 0.06, 0.035), holes=70, hole_radius=0.0045)),
        ObjectSpec("mesh_plate", N, P, None, _proc(shapes.perforate_box, (0.11, 0.08, 0.004), holes=90, hole_radius=0.005)),
        ObjectSpec("grate", N, P, None, _proc(shapes.perforate_box, (0.09, 0.09, 0.012), holes=80, hole_radius=0.004)),
        ObjectSpec("bumpy_ball", N, P, None, _proc(shapes.blob, 0.03, amplitude=0.33, max_order=6, harmonics=10)),
        ObjectSpec("knobbly_root", N, P, None, _proc(shapes.blob, 0.028, amplitude=0.4, max_order=7, harmonics=12, squash=(1.6, 1, 0.8))),
        ObjectSpec("spiky_fruit", N, P, None, _proc(shapes.blob, 0.034, amplitude=0.2, max_order=7, harmonics=10)),
        ObjectSpec("gear", N, P, None, _proc(shapes.star_prism, 0.032, 0.05, 10, 0.08)),
        ObjectSpec("star_prism", N, P, None, _proc(shapes.star_prism, 0.03, 0.08, 5, 0.15)),
        ObjectSpec("ring", N, P, None, _proc(shapes.torus, 0.04, 0.006)),
        ObjectSpec("bangle", N, P, None, _proc(shapes.torus, 0.03, 0.005)),
        ObjectSpec("small_nut", N, P, None, _proc(shapes.blob, 0.02, amplitude=0.3, max_order=5, harmonics=8)),
        ObjectSpec("tiny_cube", N, P, None, _proc(shapes.box, (0.04, 0.035, 0.03))),
        ObjectSpec("small_cone", N, P, None, _proc(shapes.cone, 0.016, 0.045)),
    ]
    return specs


@lru_cache(maxsize=1)
def catalogue() -> tuple[ObjectSpec, ...]:
    """All objects; the object id is the position in this tuple."""
    return tuple(_specs())


def pool_ids(pool: str) -> list[int]:
    """Object ids of one pool (``seen``, ``similar`` or ``novel``)."""
    return [i for i, s in enumerate(catalogue()) if s.pool == pool]


def _rescale(mesh: Mesh, size: float | tuple[float, float, float] | None) -> Mesh:
    ext = mesh.extent
    if size is None:
        factors: np.ndarray | float = 1.0
    elif isinstance(size, tuple):
        # per-axis: map the sorted extents of the mesh onto the sorted targets, axis by axis
        order = np.argsort(-ext)
        target = np.empty(3)
        target[order] = np.sort(np.asarray(size))[::-1]
        factors = target / np.maximum(ext, 1e-12)
    else:
        factors = size / float(ext.max())
    mesh = mesh.scaled(factors)
    area = surface_area(mesh)
    if area > MAX_AREA:
        shrink = max(np.sqrt(MAX_AREA / area), MIN_EXTENT / float(mesh.extent.max()))
        mesh = mesh.scaled(min(shrink, 1.0))
    return mesh


def build_mesh(obj_id: int) -> Mesh:
    """The mesh of catalogue object ``obj_id``: object frame at its bounding-box centre, metres.

    Deterministic: procedural randomness is seeded by the object id and the catalogue version.
    """
    from evaluator.synth.sampling import orient_outward

    spec = catalogue()[obj_id]
    rng = np.random.default_rng([CATALOGUE_VERSION, obj_id])
    raw = spec.build(rng)
    if not np.isfinite(raw.vertices).all():
        raise ValueError(f"object {obj_id} ({spec.name}) has non-finite vertices")
    mesh = centered(_rescale(clean(raw), spec.size))
    return orient_outward(mesh)
