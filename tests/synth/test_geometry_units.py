"""Unit tests of the generator's geometry: shapes, sampling, quaternions, file writers."""

from __future__ import annotations

import numpy as np
import pytest

from evaluator.synth import shapes
from evaluator.synth.mesh import Mesh, is_watertight, surface_area, triangle_normals
from evaluator.synth.sampling import DENSE_MIN_DENSITY, dense_cloud, model_cloud, orient_outward
from evaluator.synth.writers import annotation_xml, encode_png, matrix_to_quaternion


@pytest.fixture(scope="module")
def box_cloud():
    mesh = orient_outward(shapes.box((0.08, 0.06, 0.04)))
    points, normals = dense_cloud(mesh, np.random.default_rng(3))
    return mesh, points, normals


def test_dense_cloud_density_and_normals(box_cloud):
    mesh, points, normals = box_cloud
    assert abs(surface_area(mesh) - 2 * (0.08 * 0.06 + 0.08 * 0.04 + 0.06 * 0.04)) < 1e-12
    top = points[:, 2] > 0.02 - 1e-9
    assert top.sum() / (80 * 60) >= DENSE_MIN_DENSITY  # points per mm^2 on one face
    # every point lies on the box surface and its normal points out of it
    assert np.all(np.abs(points).max(axis=0) <= np.array([0.04, 0.03, 0.02]) + 1e-12)
    assert np.allclose(normals[top], [0, 0, 1])
    assert np.all((normals * points).sum(axis=1) > 0)


def test_dense_cloud_is_even_on_a_face(box_cloud):
    """Blue-noise-like: on a 1 mm grid of the top face, no cell is empty and none is crowded."""
    _, points, _ = box_cloud
    top = points[points[:, 2] > 0.02 - 1e-9]
    cells = np.floor((top[:, :2] + [0.04, 0.03]) / 0.001).astype(int)
    counts = np.bincount(cells[:, 0] * 60 + cells[:, 1], minlength=80 * 60)
    assert counts.min() >= 2 and counts.max() <= 16


def test_flat_face_gives_a_perfect_seal(box_cloud):
    """With every seal-ring bin populated, a suction on the middle of a flat face scores ~1."""
    from evaluator.seal import seal_scores

    _, points, _ = box_cloud
    p = np.array([[0.0, 0.0, 0.02], [0.005, -0.004, 0.02], [0.0, 0.0, -0.02]])
    d = np.array([[0.0, 0.001, 1.0], [0.0, 0.001, 1.0], [0.0, 0.001, -1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = seal_scores(p, d, points)
    assert np.all(s > 0.95), s
    # on an edge the ring is half empty: seal fails
    assert seal_scores(np.array([[0.04, 0.0, 0.02]]), np.array([[0.0, 0.001, 1.0]]), points)[0] == 0.0


def test_model_cloud_spacing(box_cloud):
    _, points, _ = box_cloud
    model = model_cloud(points)
    assert 2500 < len(model) < 20000  # ~2 mm spacing over 208 cm^2
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(model).query(model, k=2)
    assert np.median(dist[:, 1]) > 0.001


def test_orient_outward_repairs_flipped_winding():
    mesh = shapes.cylinder(0.03, 0.1)
    flipped = Mesh(mesh.vertices, mesh.triangles[:, [0, 2, 1]])
    fixed = orient_outward(flipped)
    cent = fixed.vertices[fixed.triangles].mean(axis=1)
    assert np.all((triangle_normals(fixed) * cent).sum(axis=1) > 0)


def test_procedural_shapes_are_watertight():
    """trimesh's judgement (welded vertices): the closed builders give closed surfaces; a punched
    plate or a mesh missing one triangle does not."""
    rng = np.random.default_rng(0)
    closed = [shapes.box((0.08, 0.06, 0.04)), shapes.cylinder(0.03, 0.1), shapes.cone(0.035, 0.09),
              shapes.cone(0.035, 0.09, top_radius=0.012), shapes.capsule(0.02, 0.1),
              shapes.bottle(0.03, 0.012, 0.16), shapes.torus(0.04, 0.006), shapes.star_prism(0.03, 0.08, 5, 0.15)]
    for mesh in closed:
        assert is_watertight(mesh), mesh.extent
    box = shapes.box((0.08, 0.06, 0.04))
    assert not is_watertight(Mesh(box.vertices, box.triangles[1:]))
    assert not is_watertight(shapes.perforate_box((0.1, 0.06, 0.004), rng, holes=20, hole_radius=0.004))


def test_read_obj_triangulates_polygons_in_file_order(tmp_path):
    """trimesh reads v/vt/vn records, quads, negative indices and groups; vertices stay in file
    order and each polygon keeps its winding."""
    from evaluator.synth.mesh import read_obj

    (tmp_path / "q.obj").write_text(
        "# a unit square and a triangle\no square\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
        "f 1/1/1 2/1/1 3/1/1 4/1/1\no tri\nv 0 0 1\nv 1 0 1\nv 0 1 1\nf -3 -2 -1\n")
    mesh = read_obj(str(tmp_path / "q.obj"))
    np.testing.assert_array_equal(mesh.vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                                                  [0, 0, 1], [1, 0, 1], [0, 1, 1]])
    assert mesh.vertices.dtype == np.float64 and mesh.triangles.dtype == np.int64
    assert mesh.triangles.shape == (3, 3)
    assert surface_area(mesh) == pytest.approx(1.5)
    np.testing.assert_allclose(triangle_normals(mesh), np.tile([0.0, 0.0, 1.0], (3, 1)))
    assert set(mesh.triangles[:2].ravel().tolist()) == {0, 1, 2, 3}  # the quad's two halves
    assert set(mesh.triangles[2].tolist()) == {4, 5, 6}


def test_procedural_shapes_are_closed_and_sized():
    rng = np.random.default_rng(0)
    for mesh, extent in [
        (shapes.cylinder(0.03, 0.1), (0.06, 0.06, 0.1)),
        (shapes.bottle(0.03, 0.012, 0.16), (0.06, 0.06, 0.16)),
        (shapes.capsule(0.02, 0.1), (0.04, 0.04, 0.14)),
        (shapes.torus(0.04, 0.006), (0.092, 0.092, 0.012)),
    ]:
        assert np.allclose(mesh.extent, extent, atol=2e-3), (mesh.extent, extent)
        assert np.isfinite(mesh.vertices).all()
    holes = shapes.perforate_box((0.1, 0.06, 0.004), rng, holes=20, hole_radius=0.004)
    assert surface_area(holes) < surface_area(shapes.grid_box((0.1, 0.06, 0.004), cell=0.0015)) - 20 * 0.5 * np.pi * 0.004**2


def test_quaternion_round_trip_through_the_protocol_decoder():
    from evaluator.geometry import pose_from_annotation

    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        qq = matrix_to_quaternion(R)
        assert qq[0] >= 0 and np.allclose(np.abs(qq), np.abs(q))
        pose = pose_from_annotation(np.array([0.1, -0.2, 0.5]), np.round(qq, 4))
        assert np.abs(pose[:3, :3] - R).max() < 5e-4


@pytest.mark.parametrize("axis,angle,expected", [
    ("z", 0.0, (1.0, 0.0, 0.0, 0.0)),
    ("z", 90.0, (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5))),
    ("x", -90.0, (np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0)),
    ("y", 120.0, (0.5, 0.0, np.sqrt(0.75), 0.0)),
    ("y", 240.0, (0.5, 0.0, -np.sqrt(0.75), 0.0)),  # w would be negative: the sign flips
    ("x", 180.0, (0.0, 1.0, 0.0, 0.0)),
])
def test_quaternion_order_and_sign(axis, angle, expected):
    """(w, x, y, z), w >= 0, for rotations written out by hand (right-handed, active)."""
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    R = {"x": [[1, 0, 0], [0, c, -s], [0, s, c]], "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
         "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]
    np.testing.assert_allclose(matrix_to_quaternion(np.array(R)), expected, atol=1e-12)


def test_annotation_xml_matches_the_official_format(golden_dir):
    import xml.etree.ElementTree as ET

    golden = (golden_dir / "tiny/dataset/scenes/scene_0100/realsense/annotations/0000.xml").read_text()
    pose = np.eye(4)
    pose[:3, 3] = [-0.1136, -0.0314, 0.56]
    ours = annotation_xml([17], pose[None])
    g_obj, o_obj = ET.fromstring(golden)[0], ET.fromstring(ours)[0]
    assert [c.tag for c in g_obj] == [c.tag for c in o_obj]
    assert o_obj[3].text == "-0.1136 -0.0314 0.5600" and o_obj[4].text == "1.0000 0.0000 0.0000 0.0000"
    assert ours.splitlines()[:4] == golden.splitlines()[:4]


@pytest.mark.parametrize("kind", ["u16", "u8", "rgb"])
def test_png_encoder_round_trips(kind):
    """encode_png (Pillow) gives a PNG of the official kind that decodes to the same array, and the
    same bytes for the same array (the generator is byte-deterministic)."""
    import io

    from PIL import Image

    rng = np.random.default_rng(0)
    img = {"u16": lambda: rng.integers(0, 65536, size=(5, 7)).astype(np.uint16),
           "u8": lambda: rng.integers(0, 256, size=(5, 7)).astype(np.uint8),
           "rgb": lambda: rng.integers(0, 256, size=(5, 7, 3)).astype(np.uint8)}[kind]()
    data = encode_png(img)
    assert data.startswith(b"\x89PNG") and data == encode_png(img.copy())
    with Image.open(io.BytesIO(data)) as im:
        assert im.mode == {"u16": "I;16", "u8": "L", "rgb": "RGB"}[kind]
        out = np.array(im)
    assert out.dtype == img.dtype
    np.testing.assert_array_equal(out, img)


def test_catalogue_pools_sizes_and_nan_mesh():
    from evaluator.synth import catalogue as C
    from evaluator.synth.builder import object_mesh

    cat = C.catalogue()
    assert len(cat) >= 60
    sizes = {p: len(C.pool_ids(p)) for p in C.POOLS}
    assert sizes["seen"] >= 30 and sizes["similar"] >= 12 and sizes["novel"] >= 12
    assert sum(1 for s in cat if s.kind == "pybullet") >= 20
    assert not C.random_urdf_valid(168)  # the all-NaN mesh of pybullet_data is detected
    assert C.random_urdf_valid(0)
    assert not any(s.name == "random_168" for s in cat)
    for obj_id in range(len(cat)):
        mesh = object_mesh(obj_id)
        ext = mesh.extent
        assert np.isfinite(mesh.vertices).all()
        assert C.MIN_EXTENT - 1e-3 <= ext.max() <= C.MAX_EXTENT + 1e-9, (cat[obj_id].name, ext)
        assert surface_area(mesh) <= C.MAX_AREA + 1e-9
        assert np.abs(0.5 * (mesh.vertices.max(0) + mesh.vertices.min(0))).max() < 1e-9  # bbox-centred


def test_catalogue_meshes_wind_outward():
    """Every closed catalogue mesh (welded) has positive signed volume and consistent winding after
    ``build_mesh`` (which orients outward); the open ones still enclose a positive signed volume."""
    import trimesh

    from evaluator.synth.catalogue import build_mesh, catalogue

    closed = 0
    for obj_id in range(len(catalogue())):
        mesh = build_mesh(obj_id)
        t = trimesh.Trimesh(mesh.vertices, mesh.triangles, process=True)
        assert t.volume > 0, obj_id
        if t.is_watertight:
            closed += 1
            assert t.is_winding_consistent, obj_id
    assert closed >= 55  # 61 of the 75 are closed today
