"""Byte-deterministic writers for the official file formats (same input -> identical bytes)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from evaluator.synth.mesh import Mesh

_MAT_HEADER = b"MATLAB 5.0 MAT-file, written by suctionboard synth"


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a 3x3 rotation matrix (the order and sign
    the annotation XML holds), via ``scipy.spatial.transform.Rotation`` (scalar-last, canonical)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat(canonical=True)
    return np.array([w, x, y, z])


def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{float(v):.4f}" for v in values).replace("-0.0000", "0.0000")


def annotation_xml(obj_ids: list[int], poses: np.ndarray) -> str:
    """The official per-view annotation XML: one ``<obj>`` per object, pose = object->camera (m)."""
    lines = ['<?xml version="1.0" ?>', "<scene>"]
    for obj_id, pose in zip(obj_ids, poses):
        lines += [
            "    <obj>",
            f"        <obj_id>{obj_id}</obj_id>",
            f"        <obj_name>obj_{obj_id:03d}</obj_name>",
            f"        <obj_path>models/{obj_id:03d}</obj_path>",
            f"        <pos_in_world>{_fmt(pose[:3, 3])}</pos_in_world>",
            f"        <ori_in_world>{_fmt(matrix_to_quaternion(pose[:3, :3]))}</ori_in_world>",
            "    </obj>",
        ]
    lines.append("</scene>")
    return "\n".join(lines) + "\n"


def write_point_ply(path: Path, points: np.ndarray) -> None:
    """Binary little-endian PLY with double x, y, z vertex properties (what open3d writes)."""
    pts = np.ascontiguousarray(points, dtype="<f8")
    header = ("ply\nformat binary_little_endian 1.0\ncomment Created by suctionboard synth\n"
              f"element vertex {len(pts)}\nproperty double x\nproperty double y\nproperty double z\nend_header\n")
    path.write_bytes(header.encode("ascii") + pts.tobytes())


def write_obj(path: Path, mesh: Mesh) -> None:
    """Wavefront OBJ (``textured.obj`` in the official layout; here untextured v/f records)."""
    buf = io.StringIO()
    buf.write("# suctionboard synth\n")
    np.savetxt(buf, mesh.vertices, fmt="v %.6f %.6f %.6f")
    np.savetxt(buf, mesh.triangles + 1, fmt="f %d %d %d")
    path.write_text(buf.getvalue())


def encode_png(image: np.ndarray, level: int = 2) -> bytes:
    """PNG bytes (Pillow, zlib ``level``, no metadata) of a uint8 (H,W) / (H,W,3) or uint16 (H,W)
    array; the same array gives the same bytes with the same Pillow version."""
    from PIL import Image

    img = np.asarray(image)
    grey = img.ndim == 2 and img.dtype in (np.uint8, np.uint16)
    if not (grey or (img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3)):
        raise ValueError(f"unsupported image {img.dtype} {img.shape}")
    buf = io.BytesIO()  # modes L, I;16 and RGB
    Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG", compress_level=level)
    return buf.getvalue()


def write_png(path: Path, image: np.ndarray) -> None:
    """PNG file of a uint8 (H,W) / (H,W,3) or uint16 (H,W) array."""
    path.write_bytes(encode_png(image))


def write_mat(path: Path, data: dict[str, np.ndarray]) -> None:
    """MATLAB v5 ``.mat`` (scipy.io) with a fixed header text, so the bytes do not carry a date."""
    import scipy.io

    buf = io.BytesIO()
    scipy.io.savemat(buf, data, do_compression=False)
    raw = bytearray(buf.getvalue())
    raw[:116] = _MAT_HEADER.ljust(116, b" ")
    path.write_bytes(bytes(raw))


def write_npy(path: Path, array: np.ndarray) -> None:
    np.save(path, array)


def write_dense_npz(path: Path, points: np.ndarray, normals: np.ndarray) -> None:
    """``dense_point_clouds/NNN.npz`` with keys ``points`` and ``normals`` (float64, object frame, m).

    Written through ``np.savez`` on an open file; numpy's zip entries carry a fixed timestamp.
    """
    with open(path, "wb") as fh:
        np.savez(fh, points=points.astype(np.float64), normals=normals.astype(np.float64))
