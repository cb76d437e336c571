"""Topology report: analytic meshes, defect cases, the shared real meshes, and pymeshlab as a referee."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.mesh.topology import TopologyReport, is_closed_genus0, topology_report
from hmdo_geom.mesh.trimesh import TriMesh


def _fan(quads: np.ndarray) -> np.ndarray:
    q = np.asarray(quads)
    return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def _cube() -> TriMesh:
    """Unit cube [0, 1]^3, vertex index x + 2y + 4z, faces counter-clockwise seen from outside."""
    v = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=float)
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return TriMesh(vertices=v, faces=_fan(quads))


def _icosphere(level: int) -> TriMesh:
    """Unit icosphere, outward faces, each level splitting every triangle in four."""
    p = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], dtype=float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(level):
        e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mid = v[uniq].mean(axis=1)
        v = np.concatenate([v, mid / np.linalg.norm(mid, axis=1, keepdims=True)])
        m = len(v) - len(uniq) + inv.reshape(-1, 3)  # midpoints of sides 01, 12, 20
        a, b, c = f.T
        f = np.concatenate([np.stack(s, axis=1) for s in ([a, m[:, 0], m[:, 2]], [b, m[:, 1], m[:, 0]],
                                                          [c, m[:, 2], m[:, 1]], [m[:, 0], m[:, 1], m[:, 2]])])
    return TriMesh(vertices=v, faces=f)


def _torus(n: int = 48, m: int = 24, big: float = 1.0, small: float = 0.3) -> TriMesh:
    u, w = np.meshgrid(np.arange(n) * 2 * np.pi / n, np.arange(m) * 2 * np.pi / m, indexing="ij")
    v = np.stack([(big + small * np.cos(w)) * np.cos(u), (big + small * np.cos(w)) * np.sin(u),
                  small * np.sin(w)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    idx = lambda a, b: (a % n) * m + (b % m)  # noqa: E731
    quads = np.stack([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)], axis=-1).reshape(-1, 4)
    return TriMesh(vertices=v, faces=_fan(quads))


def _grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n+1)^2 vertices of a flat grid and its n*n quads, quad (i, j) at row i * n + j."""
    y, x = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    v = np.stack([x, y, np.zeros_like(x)], axis=-1).reshape(-1, 3).astype(float)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    k = i * (n + 1) + j
    return v, np.stack([k, k + 1, k + n + 2, k + n + 1], axis=-1).reshape(-1, 4)


# --------------------------------------------------------------------------------------- analytic


def test_cube_is_closed_genus0_with_unit_volume():
    r = topology_report(_cube())
    assert (r.n_vertices, r.n_faces, r.n_edges, r.euler_characteristic) == (8, 12, 18, 2)
    assert r.is_watertight and r.is_oriented and r.is_edge_manifold and r.is_vertex_manifold
    assert r.genus == 0 and r.n_components == 1 and r.n_boundary_loops == 0
    assert r.volume == pytest.approx(1.0, abs=1e-12)
    assert r.bbox_min == (0.0, 0.0, 0.0) and r.bbox_max == (1.0, 1.0, 1.0)
    assert r.bbox_diagonal == pytest.approx(3 ** 0.5)
    assert r.problems() == [] and is_closed_genus0(r)


@pytest.mark.parametrize("level", [0, 3])
def test_icosphere_genus0_and_volume(level):
    mesh = _icosphere(level)
    r = topology_report(mesh)
    assert r.genus == 0 and r.is_watertight and r.is_oriented and is_closed_genus0(r)
    assert r.euler_characteristic == 2 and r.n_faces == 20 * 4 ** level
    if level == 0:  # exact: regular icosahedron of edge a has volume 5/12 (3 + sqrt 5) a^3
        a = np.linalg.norm(mesh.vertices[0] - mesh.vertices[11])
        assert r.volume == pytest.approx(5 / 12 * (3 + 5 ** 0.5) * a ** 3, rel=1e-12)
    else:  # inscribed in the unit sphere, within 1 % of 4/3 pi
        assert 0.99 * 4 / 3 * np.pi < r.volume < 4 / 3 * np.pi


def test_torus_genus1():
    r = topology_report(_torus())
    assert r.genus == 1 and r.euler_characteristic == 0 and r.is_watertight and r.is_oriented
    # 48 x 24 polygonal sections fall ~1.4 % short of the smooth torus' 2 pi^2 R r^2
    assert 0.98 < abs(r.volume) / (2 * np.pi ** 2 * 1.0 * 0.3 ** 2) < 1.0
    assert r.problems() == ["genus 1 (expected 0)"] and not is_closed_genus0(r)


def test_single_triangle_one_boundary_loop():
    r = topology_report(TriMesh(vertices=np.eye(3), faces=[[0, 1, 2]]))
    assert (r.n_boundary_edges, r.n_boundary_loops, r.euler_characteristic, r.genus) == (3, 1, 1, 0)
    assert not r.is_watertight and r.is_oriented
    assert any("1 boundary loops" in p for p in r.problems())


def test_inverted_cube_has_negative_volume():
    cube = _cube()
    r = topology_report(cube.copy_with(faces=cube.faces[:, ::-1]))
    assert r.volume == pytest.approx(-1.0) and r.is_oriented and r.genus == 0
    assert any("negative volume" in p for p in r.problems())


def test_flipped_face_is_not_oriented():
    f = _cube().faces.copy()
    f[0] = f[0, ::-1]
    r = topology_report(_cube().copy_with(faces=f))
    assert not r.is_oriented and r.is_watertight
    assert any("not consistently oriented" in p for p in r.problems())


def test_bowtie_vertex_is_nonmanifold():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], dtype=float)
    r = topology_report(TriMesh(vertices=v, faces=[[0, 1, 2], [0, 3, 4]]))
    assert r.n_nonmanifold_vertices == 1 and not r.is_vertex_manifold and r.is_edge_manifold
    assert r.n_components == 2  # faces touching at a vertex only: two components (as pymeshlab counts)
    assert r.n_boundary_loops == 2 and r.genus is None


def test_edge_shared_by_three_faces_is_nonmanifold():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    r = topology_report(TriMesh(vertices=v, faces=[[0, 1, 2], [1, 0, 3], [0, 1, 4]]))
    assert r.n_nonmanifold_edges == 1 and not r.is_edge_manifold and r.genus is None
    assert r.n_components == 1 and r.n_manifold_patches == 3


def test_holes_touching_at_a_corner_make_one_border_walk():
    v, quads = _grid(4)
    keep = np.ones(len(quads), dtype=bool)
    keep[[1 * 4 + 1, 2 * 4 + 2]] = False  # two interior squares sharing only the grid's centre vertex
    r = topology_report(TriMesh(vertices=v, faces=_fan(quads[keep])))
    # The centre vertex keeps two fans, each bordering both squares: walking the border within the
    # fans passes the centre twice, one figure-eight loop; with the outer border, 2 loops.
    assert r.n_boundary_loops == 2 and r.n_boundary_edges == 16 + 8
    assert r.n_nonmanifold_vertices == 1 and r.genus is None


def test_mobius_strip_is_non_orientable():
    n = 20
    t = np.arange(n) * 2 * np.pi / n
    v = np.concatenate([np.stack([np.cos(t) * (1 + s * np.cos(t / 2)), np.sin(t) * (1 + s * np.cos(t / 2)),
                                  s * np.sin(t / 2)], axis=1) for s in (-0.2, 0.2)])
    i = np.arange(n)
    a, b, c, d = i, (i + 1) % n, n + (i + 1) % n, n + i
    c = np.where(i == n - 1, 0, c)  # the half twist: the last column joins the first upside down
    b = np.where(i == n - 1, n, b)
    r = topology_report(TriMesh(vertices=v, faces=_fan(np.stack([a, b, c, d], axis=1))))
    assert r.n_boundary_loops == 1 and r.euler_characteristic == 0 and r.is_edge_manifold
    assert r.genus is None and not r.is_oriented
    assert any("non-orientable" in p for p in r.problems())


def test_duplicate_degenerate_and_unreferenced():
    cube = _cube()
    v = np.concatenate([cube.vertices, [[0.5, 0, 0], [9, 9, 9]]])  # 8: edge midpoint, 9: unreferenced
    f = np.concatenate([cube.faces, cube.faces[[3]][:, [1, 2, 0]], [[0, 8, 1], [0, 0, 1]]])
    r = topology_report(TriMesh(vertices=v, faces=f))
    assert r.n_duplicate_faces == 1 and r.n_degenerate_faces == 2
    assert r.n_unreferenced_vertices == 1 and r.n_referenced_vertices == 9
    assert r.bbox_max == (1.0, 1.0, 1.0)  # the unreferenced far vertex is not in the box
    assert not r.is_watertight and not is_closed_genus0(r)
    text = " ".join(r.problems())
    assert "1 duplicate faces" in text and "2 degenerate faces" in text and "1 unreferenced" in text


def test_empty_and_report_types():
    r = topology_report(TriMesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3))))
    assert r.n_faces == 0 and r.genus is None and r.bbox_min is None and r.problems() == ["no faces"]
    d = topology_report(_torus()).to_dict()
    assert set(d) == {f for f in TopologyReport.__dataclass_fields__}
    json.dumps(d)  # plain types only
    assert all(type(x) in (int, float, bool, list, type(None)) for x in d.values())
    assert all(type(x) is float for x in d["bbox_min"])


def test_input_mesh_not_modified():
    mesh = _torus(8, 6)
    before = mesh.faces.copy(), mesh.vertices.copy()
    topology_report(mesh)
    assert np.array_equal(mesh.faces, before[0]) and np.array_equal(mesh.vertices, before[1])


# ------------------------------------------------------------------------------------- real meshes

# What ../shared/data/README.md lists, as measured here. Two README entries do not hold for the file
# as indexed (this project never merges vertices): beetle's "genus 1" is genus 0 (chi = -9 with 11
# boundary loops: 2 - 2g - 11 = -9; pymeshlab agrees), and cow's "1 non-manifold edge" only appears
# once its one pair of coincident vertices is merged (test_cow_nonmanifold_edge_needs_merged_vertices).
# bun_zipper_res4's "53 components" is the number of manifold patches; edge-connected components
# (pymeshlab's connected_components_number) are 2, vertex-connected ones 1.
EXPECTED = {
    "camelhead.off": dict(n_boundary_loops=1, genus=0, n_components=1),
    "beetle.off": dict(n_boundary_loops=11, genus=0, n_boundary_edges=1136),
    "cow.off": dict(is_watertight=True, genus=0, n_nonmanifold_edges=0),
    "fertility.off": dict(is_watertight=True, genus=4, n_boundary_loops=0, euler_characteristic=-6),
    "halftunnel.off": dict(n_boundary_loops=3, genus=0),
    "bun_zipper.ply": dict(n_boundary_loops=5, n_unreferenced_vertices=1113, genus=0, n_duplicate_faces=0),
    "bun_zipper_res4.ply": dict(n_manifold_patches=53, n_components=2, n_nonmanifold_edges=70,
                                n_duplicate_faces=40, n_nonmanifold_vertices=4, genus=None),
    "plane_holes.obj": dict(n_boundary_loops=27, genus=0, n_components=1),
}


@pytest.fixture(scope="module")
def reports(shared_data):
    return {name: (m := load_mesh(shared_data / "meshes" / name), topology_report(m)) for name in EXPECTED}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_shared_mesh_topology(reports, name):
    r = reports[name][1].to_dict()
    assert {k: r[k] for k in EXPECTED[name]} == EXPECTED[name]
    assert r["is_oriented"]


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_shared_mesh_matches_pymeshlab(reports, name):
    pymeshlab = pytest.importorskip("pymeshlab")
    mesh, r = reports[name]
    ms = pymeshlab.MeshSet()  # the same arrays, not MeshLab's file loader, so the vertex sets agree
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.vertices, face_matrix=mesh.faces))
    pm = ms.get_topological_measures()
    # Counted alike: pymeshlab's vertices_number includes unreferenced vertices (= our n_vertices) and
    # reports them separately; its components are faces joined through edges, non-manifold ones included.
    assert pm["vertices_number"] == r.n_vertices and pm["unreferenced_vertices"] == r.n_unreferenced_vertices
    assert pm["faces_number"] == r.n_faces and pm["edges_number"] == r.n_edges
    assert pm["boundary_edges"] == r.n_boundary_edges
    assert pm["non_two_manifold_edges"] == r.n_nonmanifold_edges
    assert pm["connected_components_number"] == r.n_components
    assert pm["is_mesh_two_manifold"] == (r.is_edge_manifold and r.is_vertex_manifold)
    if r.is_edge_manifold:
        assert pm["non_two_manifold_vertices"] == r.n_nonmanifold_vertices
        assert pm["number_holes"] == r.n_boundary_loops and pm["genus"] == r.genus
    else:  # pymeshlab gives genus and holes -1, and skips vertices on non-manifold edges when it
        # counts non-manifold vertices (res4: 3 of our 4; the 4th lies on a non-manifold edge)
        assert pm["genus"] == -1 and r.genus is None
        assert pm["non_two_manifold_vertices"] <= r.n_nonmanifold_vertices
    if r.is_watertight:
        assert ms.get_geometric_measures()["mesh_volume"] == pytest.approx(r.volume, rel=1e-6)


def test_cow_nonmanifold_edge_needs_merged_vertices(reports):
    mesh = reports["cow.off"][0]
    uniq, inv = np.unique(mesh.vertices, axis=0, return_inverse=True)
    assert len(mesh.vertices) - len(uniq) == 1  # one coincident vertex pair, kept apart by our loader
    merged = topology_report(TriMesh(vertices=uniq, faces=inv.reshape(-1)[mesh.faces]))
    assert merged.n_nonmanifold_edges == 1


def test_shared_mesh_problems_are_readable(reports):
    assert reports["cow.off"][1].problems() == [] and is_closed_genus0(reports["cow.off"][1])
    assert reports["fertility.off"][1].problems() == ["genus 4 (expected 0)"]
    res4 = " | ".join(reports["bun_zipper_res4.ply"][1].problems())
    assert "70 non-manifold edges" in res4 and "40 duplicate faces" in res4 and "2 connected" in res4
