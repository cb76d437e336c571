"""Mesh I/O: exact round trips that keep vertex order, every PLY/OBJ/OFF variant, real files, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hmdo_geom.mesh.io import SUPPORTED_EXTENSIONS, load_mesh, save_mesh
from hmdo_geom.mesh.trimesh import TriMesh

FORMATS = [("ply", True), ("ply", False), ("obj", True), ("off", True)]


@pytest.fixture
def mesh() -> TriMesh:
    """A tetrahedron whose vertices are shuffled among 3 unreferenced ones, with colours and normals."""
    rng = np.random.default_rng(7)
    v = rng.normal(size=(7, 3)) * 0.1
    faces = np.array([[6, 1, 4], [4, 1, 2], [2, 1, 6], [6, 4, 2]])  # vertices 0, 3, 5 unreferenced
    colors = rng.integers(0, 256, size=(7, 3), dtype=np.uint8)
    colors[0] = [0, 0, 0]
    colors[1] = [255, 255, 255]
    colors[2] = [1, 1, 1]  # 0..1 integer values must not be mistaken for floats
    normals = v / np.linalg.norm(v, axis=1, keepdims=True)
    return TriMesh(vertices=v, faces=faces, vertex_colors=colors, vertex_normals=normals)


@pytest.mark.parametrize(("ext", "binary"), FORMATS)
def test_round_trip_keeps_vertex_order_colours_and_unreferenced(tmp_path, mesh, ext, binary):
    path = save_mesh(tmp_path / f"m.{ext}", mesh, binary=binary)
    assert path == tmp_path / f"m.{ext}"
    back = load_mesh(path)
    assert np.array_equal(back.vertices, mesh.vertices)  # bit-exact, same order, nothing dropped
    assert np.array_equal(back.faces, mesh.faces)
    assert np.array_equal(back.vertex_colors, mesh.vertex_colors)
    if ext == "off":  # OFF carries no normals in what we write
        assert back.vertex_normals is None
    else:
        assert np.array_equal(back.vertex_normals, mesh.vertex_normals)
    assert back.metadata["source"] == str(path)
    assert [p.name for p in tmp_path.iterdir()] == [f"m.{ext}"]  # atomic: no temporary left behind


@pytest.mark.parametrize(("ext", "binary"), FORMATS)
def test_round_trip_without_colours_or_normals(tmp_path, mesh, ext, binary):
    bare = TriMesh(vertices=mesh.vertices, faces=mesh.faces)
    back = load_mesh(save_mesh(tmp_path / "sub" / f"m.{ext}", bare, binary=binary))
    assert np.array_equal(back.vertices, bare.vertices) and np.array_equal(back.faces, bare.faces)
    assert back.vertex_colors is None and back.vertex_normals is None


@pytest.mark.parametrize(("ext", "binary"), FORMATS)
def test_meshlab_reads_what_we_write(tmp_path, mesh, ext, binary):
    pymeshlab = pytest.importorskip("pymeshlab")
    path = save_mesh(tmp_path / f"m.{ext}", mesh, binary=binary)
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    pm = ms.current_mesh()
    assert np.allclose(pm.vertex_matrix(), mesh.vertices, atol=1e-7)  # same order, unreferenced kept
    assert np.array_equal(pm.face_matrix(), mesh.faces)
    assert np.array_equal(np.round(pm.vertex_color_matrix()[:, :3] * 255), mesh.vertex_colors)


def test_open3d_reads_binary_ply(tmp_path, mesh):
    o3d = pytest.importorskip("open3d")
    t = o3d.io.read_triangle_mesh(str(save_mesh(tmp_path / "m.ply", mesh)))
    assert np.allclose(np.asarray(t.vertices), mesh.vertices)
    assert np.array_equal(np.asarray(t.triangles), mesh.faces)


def test_binary_big_endian_float_colours_extra_properties_and_polygons(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]], dtype=np.float32)
    rgba = np.array([[0, 0.5, 1, 1]] * 5, dtype=np.float32)
    header = ("ply\nformat binary_big_endian 1.0\ncomment made by hand\n"
              "element vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
              "property float confidence\nproperty float red\nproperty float green\nproperty float blue\n"
              "property float alpha\nelement face 2\nproperty list int uint vertex_index\n"
              "property uchar flags\nelement edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n")
    vrec = np.empty(5, dtype=[("p", ">f4", 3), ("c", ">f4"), ("rgba", ">f4", 4)])
    vrec["p"], vrec["c"], vrec["rgba"] = v, 0.5, rgba
    faces = (np.array([4, 0, 1, 2, 3], ">i4").tobytes() + np.array([3], ">i4").tobytes()
             + np.array([0, 2, 1], ">u4").tobytes())
    face_bytes = faces[:20] + b"\x07" + faces[20:] + b"\x00"
    path = tmp_path / "big.ply"
    path.write_bytes(header.encode() + vrec.tobytes() + face_bytes + np.array([0, 1], ">i4").tobytes())
    m = load_mesh(path)
    assert np.array_equal(m.vertices, v.astype(np.float64))
    assert np.array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [0, 2, 1]])  # quad fanned, order kept
    assert np.array_equal(m.vertex_colors[0], [0, 128, 255])
    assert m.metadata["format"] == "ply-binary_big_endian"


def test_binary_ply_with_mixed_polygons_matches_ascii(tmp_path):
    v = np.arange(18, dtype=np.float64).reshape(6, 3)
    polys = [[0, 1, 2, 3], [3, 4, 5], [0, 2, 4, 5, 1]]
    head = ("ply\nformat {} 1.0\nelement vertex 6\nproperty double x\nproperty double y\nproperty double z\n"
            "element face 3\nproperty list uchar int vertex_indices\nend_header\n")
    binary = head.format("binary_little_endian").encode() + v.astype("<f8").tobytes()
    for p in polys:
        binary += bytes([len(p)]) + np.asarray(p, "<i4").tobytes()
    text = head.format("ascii") + "\n".join(" ".join(map(str, r)) for r in v.tolist()) + "\n"
    text += "\n".join(f"{len(p)} " + " ".join(map(str, p)) for p in polys) + "\n"
    (tmp_path / "b.ply").write_bytes(binary)
    (tmp_path / "a.ply").write_text(text)
    mb, ma = load_mesh(tmp_path / "b.ply"), load_mesh(tmp_path / "a.ply")
    expected = [[0, 1, 2], [0, 2, 3], [3, 4, 5], [0, 2, 4], [0, 4, 5], [0, 5, 1]]
    assert np.array_equal(mb.faces, expected) and np.array_equal(ma.faces, expected)
    assert np.array_equal(mb.vertices, v) and np.array_equal(ma.vertices, v)


def test_obj_corner_forms_negative_indices_colours_and_comments(tmp_path):
    text = """# comment
mtllib x.mtl
o thing
v 0 0 0 1 0 0
v 1 0 0 0 1 0
v 1 1 0 0 0 1
v 0 1 0 0.5 0.5 0.5
v 9 9 9 1 1 1
vt 0 0
vt 1 0
vn 0 0 1
usemtl m
s off
f 1/1 2/2 3/1
f 1//1 3//1 4//1  # trailing comment
f -5/1/1 -3/2/1 -2/1/1
f 1 2 3 4
l 1 2
"""
    (tmp_path / "t.obj").write_text(text)
    m = load_mesh(tmp_path / "t.obj")
    assert m.n_vertices == 5  # vertex 5 is unreferenced and kept
    assert np.array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [0, 2, 3], [0, 1, 2], [0, 2, 3]])
    assert np.array_equal(m.vertex_colors, [[255, 0, 0], [0, 255, 0], [0, 0, 255], [128, 128, 128],
                                            [255, 255, 255]])
    assert m.vertex_normals is None  # one vn for five v: not per-vertex normals


def test_obj_two_slash_forms_mixed_and_per_vertex_normals(tmp_path):
    v = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n" + "vn 0 0 1\n" * 4
    (tmp_path / "mix.obj").write_text(v + "f 1//1 2//2 3//3\nf 1/1/1 3/1/3 4/1/4\n")
    assert np.array_equal(load_mesh(tmp_path / "mix.obj").faces, [[0, 1, 2], [0, 2, 3]])
    (tmp_path / "vn.obj").write_text(v + "f 1//1 2//2 3//3\nf 1//1 3//3 4//4\n")
    assert np.array_equal(load_mesh(tmp_path / "vn.obj").vertex_normals, [[0, 0, 1]] * 4)


def test_off_variants(tmp_path):
    (tmp_path / "a.off").write_text("OFF 4 2 0\n# a comment\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n"
                                    "4 0 1 2 3 255 0 0\n3 0 2 1\n")
    a = load_mesh(tmp_path / "a.off")
    assert np.array_equal(a.faces, [[0, 1, 2], [0, 2, 3], [0, 2, 1]]) and a.vertex_colors is None
    (tmp_path / "c.off").write_text("COFF\n3 1 3\n0 0 0 255 0 0 255\n1 0 0 0 1 0 255\n0 1 0 0 0 1 255\n3 0 1 2\n")
    c = load_mesh(tmp_path / "c.off")
    assert np.array_equal(c.vertex_colors, [[255, 0, 0], [0, 1, 0], [0, 0, 1]])  # alpha 255: 0..255 ints
    (tmp_path / "f.off").write_text("COFF\n3 1 0\n0 0 0 1 0 0\n1 0 0 0 1 0\n0 1 0 0 0 0.5\n3 0 1 2\n")
    assert np.array_equal(load_mesh(tmp_path / "f.off").vertex_colors, [[255, 0, 0], [0, 255, 0], [0, 0, 128]])
    (tmp_path / "n.off").write_text("NOFF\n3 1 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n")
    assert np.array_equal(load_mesh(tmp_path / "n.off").vertex_normals, [[0, 0, 1]] * 3)


MESHES = {  # name: (vertices, triangles after fan triangulation)
    "camelhead.off": (11381, 22704), "beetle.off": (19887, 38656), "cow.off": (2762, 5520),
    "fertility.off": (4494, 9000), "halftunnel.off": (831, 1568), "bun_zipper.ply": (35947, 69451),
    "bun_zipper_res4.ply": (453, 948), "plane_holes.obj": (8519, 16747),
}


@pytest.mark.parametrize("name", sorted(MESHES))
def test_shared_meshes_load_with_every_vertex_in_file_order(shared_data, name):
    path = shared_data / "meshes" / name
    m = load_mesh(path)
    assert (m.n_vertices, m.n_faces) == MESHES[name]
    assert m.metadata["source"] == str(path)
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))  # MeshLab's own loader keeps these files' vertex order too
    assert np.allclose(ms.current_mesh().vertex_matrix(), m.vertices, rtol=0, atol=1e-6 * np.ptp(m.vertices))
    if name != "halftunnel.off":  # quads: MeshLab splits them along the other diagonal
        assert np.array_equal(ms.current_mesh().face_matrix(), m.faces)


def test_shared_ply_round_trips_exactly(shared_data, tmp_path):
    m = load_mesh(shared_data / "meshes" / "bun_zipper.ply")  # 1,113 unreferenced vertices
    for ext, binary in FORMATS:
        back = load_mesh(save_mesh(tmp_path / f"b.{ext}", m, binary=binary))
        assert np.array_equal(back.vertices, m.vertices) and np.array_equal(back.faces, m.faces)


def test_million_vertex_binary_ply_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    m = TriMesh(vertices=rng.normal(size=(1_000_000, 3)), faces=rng.integers(0, 1_000_000, (2_000_000, 3)),
                vertex_colors=rng.integers(0, 256, (1_000_000, 3), dtype=np.uint8))
    path = save_mesh(tmp_path / "big.ply", m)
    back = load_mesh(path)  # the structured-dtype path (no per-face Python loop)
    assert np.array_equal(back.faces, m.faces) and np.array_equal(back.vertex_colors, m.vertex_colors)


# ------------------------------------------------------------------------------------------- errors


def _good_binary_ply(tmp_path: Path) -> Path:
    m = TriMesh(vertices=np.eye(3), faces=[[0, 1, 2], [2, 1, 0]])
    return save_mesh(tmp_path / "good.ply", m)


def test_truncated_binary_ply(tmp_path):
    data = _good_binary_ply(tmp_path).read_bytes()
    for cut, part in [(len(data) - 5, "face"), (len(data) - 2 * 13 - 30, "vertex")]:
        bad = tmp_path / f"cut{cut}.ply"
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=rf"cut{cut}\.ply: {part}: .*truncated"):
            load_mesh(bad)


def test_garbage_headers(tmp_path):
    cases = {
        "nomagic.ply": (b"plx\nformat ascii 1.0\n", r"expected 'ply'"),
        "noend.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\n", r"end_header"),
        "count.ply": (b"ply\nformat ascii 1.0\nelement vertex three\nproperty float x\nend_header\n",
                      r"header: expected 'element vertex N', got 'element vertex three'"),
        "fmt.ply": (b"ply\nformat binary_middle_endian 1.0\nend_header\n", r"header: expected 'format"),
        "prop.ply": (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quaternion x\nend_header\n",
                     r"header: expected 'property TYPE NAME'"),
        "junk.off": (b"\x00\x01garbage\n", r"header: expected 'OFF'"),
        "counts.off": (b"OFF\nthree two\n", r"header: expected 'n_vertices n_faces"),
        "text.ply": (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                     b"property float z\nend_header\n0 zero 0\n", r"vertex: expected numbers, got 'zero'"),
        "noxyz.ply": (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float u\nend_header\n1\n",
                      r"vertex: expected properties x, y, z"),
    }
    for name, (data, msg) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ValueError, match=rf"{name.replace('.', '[.]')}: .*{msg}"):
            load_mesh(tmp_path / name)


@pytest.mark.parametrize(("name", "text"), [
    ("i.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
              "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"),
    ("i.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n"),
    ("n.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n"),
    ("i.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"),
])
def test_face_index_out_of_range(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    with pytest.raises(ValueError, match=rf"{name.replace('.', '[.]')}: faces: vertex index .* out of range"):
        load_mesh(tmp_path / name)


def test_missing_file_and_unknown_extension(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.ply"):
        load_mesh(tmp_path / "nothere.ply")
    (tmp_path / "m.stl").write_bytes(b"solid")
    for call in (lambda: load_mesh(tmp_path / "m.stl"),
                 lambda: save_mesh(tmp_path / "m.stl", TriMesh(vertices=np.eye(3), faces=[[0, 1, 2]]))):
        with pytest.raises(ValueError, match=r"m\.stl: unsupported mesh format '\.stl'") as err:
            call()
        assert all(ext in str(err.value) for ext in SUPPORTED_EXTENSIONS)


def test_failed_write_leaves_old_file(tmp_path, mesh, monkeypatch):
    path = save_mesh(tmp_path / "m.ply", mesh)
    before = path.read_bytes()
    import hmdo_geom.mesh.io as mio

    def boom(*_args, **_kw):
        raise RuntimeError("disk full")
    monkeypatch.setattr(mio, "_ply_bytes", boom)
    with pytest.raises(RuntimeError):
        save_mesh(path, mesh)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.ply"]
