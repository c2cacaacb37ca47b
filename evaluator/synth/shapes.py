"""Procedural object shapes, all in metres, object frame centred near the origin.

Every builder returns a :class:`~evaluator.synth.mesh.Mesh` with outward winding. Sizes are the
real sizes of the object (no later normalisation is needed, though the catalogue may rescale).
Boxes, cylinders, pointed cones and capsules are ``trimesh.creation`` primitives; the shapes trimesh
has no primitive for (truncated cones, bottles, blobs, tori, star sections, the finely gridded box a
perforation needs) are numpy grids.
"""

from __future__ import annotations

import numpy as np

from evaluator.synth.mesh import Mesh, clean, grid_mesh, merge


def _primitive(t: trimesh.Trimesh) -> Mesh:  # noqa: F821 -- trimesh imported lazily
    return Mesh(np.asarray(t.vertices, dtype=np.float64), np.asarray(t.faces, dtype=np.int64))

_FACES = (  # (normal axis, sign, column axis, row axis) with column x row = outward normal
    (0, +1, 1, 2), (0, -1, 2, 1),
    (1, +1, 2, 0), (1, -1, 0, 2),
    (2, +1, 0, 1), (2, -1, 1, 0),
)


def box(size: tuple[float, float, float]) -> Mesh:
    """Axis-aligned box of edge lengths ``size`` (m), 12 triangles (``trimesh.creation.box``)."""
    import trimesh

    return _primitive(trimesh.creation.box(extents=np.asarray(size, dtype=np.float64)))


def grid_box(size: tuple[float, float, float], cell: float = 0.01) -> Mesh:
    """Axis-aligned box of edge lengths ``size`` (m), faces gridded at about ``cell`` metres (for
    :func:`perforate`, which removes whole triangles)."""
    half = np.asarray(size, dtype=np.float64) / 2
    faces = []
    for axis, sign, ca, ra in _FACES:
        nc = max(2, int(np.ceil(2 * half[ca] / cell)) + 1)
        nr = max(2, int(np.ceil(2 * half[ra] / cell)) + 1)
        cu = np.linspace(-half[ca], half[ca], nc)
        rv = np.linspace(-half[ra], half[ra], nr)
        grid = np.zeros((nr, nc, 3))
        grid[..., axis] = sign * half[axis]
        grid[..., ca] = cu[None, :]
        grid[..., ra] = rv[:, None]
        faces.append(grid_mesh(grid, wrap_cols=False))
    return clean(merge(faces))


def revolve(radii: np.ndarray, heights: np.ndarray, segments: int = 64,
            radial: np.ndarray | None = None) -> Mesh:
    """Surface of revolution of the profile ``(radii[k], heights[k])`` (bottom to top, metres).

    ``radial`` (segments,) optionally multiplies the radius per angle (star or oval sections).
    Profile rows with radius 0 close the poles.
    """
    theta = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    scale = np.ones(segments) if radial is None else np.asarray(radial, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)[:, None] * scale[None, :]
    grid = np.stack([r * np.cos(theta), r * np.sin(theta),
                     np.broadcast_to(np.asarray(heights, dtype=np.float64)[:, None], r.shape)], axis=-1)
    return clean(grid_mesh(grid, wrap_cols=True))


def _side(radius: float, z0: float, z1: float, cell: float) -> tuple[np.ndarray, np.ndarray]:
    n = max(2, int(np.ceil((z1 - z0) / cell)) + 1)
    return np.full(n, radius), np.linspace(z0, z1, n)


def _disc(radius: float, z: float, cell: float, up: bool) -> tuple[np.ndarray, np.ndarray]:
    n = max(2, int(np.ceil(radius / cell)) + 1)
    r = np.linspace(0.0, radius, n)
    r = r if not up else r[::-1]
    return r, np.full(n, z)


def cylinder(radius: float, height: float, segments: int = 64, cell: float = 0.01,
             radial: np.ndarray | None = None) -> Mesh:
    """Closed cylinder along z, centred at the origin: ``trimesh.creation.cylinder`` with
    ``segments`` sections, or a revolved grid (rings about ``cell`` m apart) when ``radial`` shapes
    the section."""
    if radial is None:
        import trimesh

        return _primitive(trimesh.creation.cylinder(radius=radius, height=height, sections=segments))
    h = height / 2
    rb, zb = _disc(radius, -h, cell, up=False)
    rs, zs = _side(radius, -h, h, cell)
    rt, zt = _disc(radius, h, cell, up=True)
    return revolve(np.concatenate([rb, rs[1:-1], rt]), np.concatenate([zb, zs[1:-1], zt]), segments, radial)


def cone(radius: float, height: float, top_radius: float = 0.0, segments: int = 64, cell: float = 0.01) -> Mesh:
    """Closed (truncated) cone along z, base at -height/2: ``trimesh.creation.cone`` when pointed,
    a revolved grid when truncated (``top_radius`` > 0)."""
    h = height / 2
    if top_radius <= 0:
        import trimesh

        tip = trimesh.creation.cone(radius=radius, height=height, sections=segments)
        tip.apply_translation([0.0, 0.0, -h])
        return _primitive(tip)
    rb, zb = _disc(radius, -h, cell, up=False)
    n = max(2, int(np.ceil(height / cell)) + 1)
    rs, zs = np.linspace(radius, top_radius, n), np.linspace(-h, h, n)
    parts_r, parts_z = [rb, rs[1:]], [zb, zs[1:]]
    if top_radius > 0:
        rt, zt = _disc(top_radius, h, cell, up=True)
        parts_r.append(rt[1:])
        parts_z.append(zt[1:])
    return revolve(np.concatenate(parts_r), np.concatenate(parts_z), segments)


def capsule(radius: float, length: float, segments: int = 48, rings: int = 12) -> Mesh:
    """Capsule along z: cylinder of ``length`` (m, without the caps) with hemispherical ends
    (``trimesh.creation.capsule``, ``segments`` around, ``rings`` per hemisphere)."""
    import trimesh

    return _primitive(trimesh.creation.capsule(height=length, radius=radius, count=[segments, rings]))


def bottle(body_radius: float, neck_radius: float, height: float, shoulder: float = 0.7,
           segments: int = 64) -> Mesh:
    """Bottle by revolution: body, smooth shoulder, neck and flat cap, standing along z."""
    h0 = -height / 2
    t = np.linspace(0, 1, 10)
    z_sh0, z_sh1 = h0 + shoulder * height, h0 + (shoulder + 0.15) * height
    shoulder_r = neck_radius + (body_radius - neck_radius) * 0.5 * (1 + np.cos(np.pi * t))
    rb, zb = _disc(body_radius, h0, 0.01, up=False)
    rs, zs = _side(body_radius, h0, z_sh0, 0.01)
    rn, zn = _side(neck_radius, z_sh1, height / 2, 0.01)
    rt, zt = _disc(neck_radius, height / 2, 0.01, up=True)
    radii = np.concatenate([rb, rs[1:], shoulder_r[1:], rn[1:], rt[1:]])
    heights = np.concatenate([zb, zs[1:], z_sh0 + (z_sh1 - z_sh0) * t[1:], zn[1:], zt[1:]])
    return revolve(radii, heights, segments)


def blob(radius: float, rng: np.random.Generator, amplitude: float = 0.15, harmonics: int = 6,
         max_order: int = 4, squash: tuple[float, float, float] = (1.0, 1.0, 1.0),
         rows: int = 48, cols: int = 96) -> Mesh:
    """A closed star-shaped surface r(theta, phi) = radius (1 + amplitude * sum of random harmonics).

    Small ``amplitude``/``max_order`` gives pebbles and fruit; large ones give bumpy, curved, hard shapes.
    """
    phi = np.linspace(-np.pi / 2, np.pi / 2, rows)[:, None]
    theta = np.linspace(0, 2 * np.pi, cols, endpoint=False)[None, :]
    bump = np.zeros((rows, cols))
    for _ in range(harmonics):
        m = int(rng.integers(1, max_order + 1))
        n = int(rng.integers(1, max_order + 1))
        bump += rng.normal() * np.sin(m * theta + rng.uniform(0, 2 * np.pi)) * np.cos(n * phi + rng.uniform(0, np.pi))
    bump *= amplitude / max(np.abs(bump).max(), 1e-9)
    r = radius * (1 + bump)
    grid = np.stack([r * np.cos(phi) * np.cos(theta), r * np.cos(phi) * np.sin(theta),
                     np.broadcast_to(r * np.sin(phi), r.shape)], axis=-1) * np.asarray(squash)
    return clean(grid_mesh(grid, wrap_cols=True))


def torus(major: float, minor: float, rows: int = 32, cols: int = 96) -> Mesh:
    """Torus around z with ring radius ``major`` and tube radius ``minor`` (m)."""
    psi = np.linspace(0, 2 * np.pi, rows, endpoint=False)[:, None]
    theta = np.linspace(0, 2 * np.pi, cols, endpoint=False)[None, :]
    ring = major + minor * np.cos(psi)
    grid = np.stack([ring * np.cos(theta), ring * np.sin(theta),
                     np.broadcast_to(minor * np.sin(psi), (rows, cols))], axis=-1)
    return grid_mesh(grid, wrap_cols=True, wrap_rows=True)


def star_prism(radius: float, height: float, points: int, depth: float, segments: int = 180) -> Mesh:
    """Prism of a star/gear section: radius(theta) = radius (1 + depth cos(points theta))."""
    theta = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    return cylinder(radius, height, segments=segments, cell=0.005, radial=1 + depth * np.cos(points * theta))


def perforate(mesh: Mesh, rng: np.random.Generator, hole_radius: float, holes: int, axis: int = 2) -> Mesh:
    """Punch ``holes`` random through-holes of ``hole_radius`` (m) along ``axis`` (porous objects).

    Triangles whose centroid lies inside a hole are removed; the mesh needs a fine grid (box cell).
    """
    other = [a for a in range(3) if a != axis]
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    centres = rng.uniform(lo[other] + hole_radius, hi[other] - hole_radius, size=(holes, 2))
    cent = mesh.vertices[mesh.triangles].mean(axis=1)[:, other]
    d2 = ((cent[:, None, :] - centres[None, :, :]) ** 2).sum(axis=-1)
    keep = (d2 > hole_radius**2).all(axis=1)
    return clean(Mesh(mesh.vertices, mesh.triangles[keep]))


def perforate_box(size: tuple[float, float, float], rng: np.random.Generator, holes: int,
                  hole_radius: float) -> Mesh:
    """A porous block or plate: a finely gridded box with ``holes`` through its smallest axis."""
    axis = int(np.argmin(size))
    return perforate(grid_box(size, cell=0.0015), rng, hole_radius, holes, axis=axis)
