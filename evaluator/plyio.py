"""Minimal PLY reader: vertex positions only (what the protocol uses from ``nontextured.ply``).

Kept rather than trimesh (which the generator uses for its meshes) for exact parity with the
official loader, open3d's ``read_point_cloud``: an ASCII file's ``float`` values are parsed to
float64 as written (trimesh rounds them to the declared float32 first: ``0.1`` becomes
``0.10000000149011612``), an empty cloud is an empty (0,3) array (trimesh returns an empty scene),
and every vertex is kept in file order. It also keeps the evaluator's core install at numpy and
scipy. Binary values are widened exactly from the stored type, as both do.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


class PlyError(ValueError):
    """A PLY file this reader cannot interpret."""


def read_ply_points(path: str | Path) -> np.ndarray:
    """Vertex positions of a PLY file as (N,3) float64 (values widened exactly from the stored type).

    Supports ``ascii``, ``binary_little_endian`` and ``binary_big_endian``; the vertex element must
    come first when other elements (faces) follow it in a binary file.
    """
    data = Path(path).read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise PlyError(f"{path}: not a PLY file")
    nl = data.find(b"\n", end)
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data[nl + 1 :]
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in header:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property" and elements:
            if parts[1] == "list":
                elements[-1][2].append((parts[-1], "list"))
            else:
                elements[-1][2].append((parts[2], parts[1]))
    if fmt is None:
        raise PlyError(f"{path}: no format line")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise PlyError(f"{path}: no vertex element")
    vi = names.index("vertex")
    _, count, props = elements[vi]
    prop_names = [p[0] for p in props]
    for axis in ("x", "y", "z"):
        if axis not in prop_names:
            raise PlyError(f"{path}: vertex has no '{axis}' property")
    if fmt == "ascii":
        lines = body.decode("ascii").split("\n")
        start = sum(e[1] for e in elements[:vi])
        rows = [ln.split() for ln in lines[start : start + count]]
        cols = [prop_names.index(a) for a in ("x", "y", "z")]
        return np.array([[float(r[c]) for c in cols] for r in rows], dtype=np.float64).reshape(-1, 3)
    if vi != 0:
        raise PlyError(f"{path}: binary PLY with elements before 'vertex' is not supported")
    if any(t == "list" for _, t in props):
        raise PlyError(f"{path}: list properties on vertices are not supported")
    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(n, order + _PLY_TYPES[t]) for n, t in props])
    verts = np.frombuffer(body, dtype=dtype, count=count)
    return np.stack([verts["x"], verts["y"], verts["z"]], axis=1).astype(np.float64)
