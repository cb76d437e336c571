"""The 12 procedural zodiac dolls: topology, template budget, size, frame, texture, determinism."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.synth.dolls import DOLL_KINDS, DollInfo, doll_info, make_doll


@dataclass(frozen=True, kw_only=True)
class Topo:
    n_vertices: int
    n_edges: int
    n_faces: int
    n_components: int
    n_boundary_edges: int
    n_nonmanifold_edges: int
    consistently_oriented: bool
    euler: int
    volume: float
    min_area: float
    min_angle_deg: float


def topology(mesh: TriMesh) -> Topo:
    """Independent numpy topology of a triangle mesh (counts only referenced vertices)."""
    F = mesh.faces
    used = np.unique(F)
    V = mesh.vertices
    edges = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    directed = F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    n_directed = len(np.unique(directed, axis=0))
    adj = coo_matrix((np.ones(len(uniq)), (uniq[:, 0], uniq[:, 1])), shape=(len(V), len(V)))
    labels = connected_components(adj, directed=False)[1]
    n_comp = len(np.unique(labels[used]))
    tri = V[F]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    volume = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6)
    angles = []
    for i in range(3):
        u = tri[:, (i + 1) % 3] - tri[:, i]
        w = tri[:, (i + 2) % 3] - tri[:, i]
        c = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        angles.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return Topo(n_vertices=len(used), n_edges=len(uniq), n_faces=len(F), n_components=n_comp,
                n_boundary_edges=int((counts == 1).sum()), n_nonmanifold_edges=int((counts > 2).sum()),
                consistently_oriented=n_directed == len(directed), euler=len(used) - len(uniq) + len(F),
                volume=volume, min_area=float(0.5 * np.linalg.norm(cross, axis=1).min()),
                min_angle_deg=float(np.min(angles)))


def assert_valid_doll(mesh: TriMesh) -> None:
    t = topology(mesh)
    assert t.n_components == 1
    assert t.n_boundary_edges == 0, "not watertight"
    assert t.n_nonmanifold_edges == 0
    assert t.consistently_oriented
    assert t.euler == 2, f"genus {(2 - t.euler) / 2}"
    assert t.volume > 0, "inward orientation"
    assert t.n_vertices == mesh.n_vertices, "unreferenced vertices"
    assert 6000 <= t.n_vertices <= 13000
    assert 12000 <= t.n_faces <= 25000
    assert t.min_area > 1e-9 and t.min_angle_deg > 5.0, "degenerate or sliver faces"
    lo, hi = mesh.bounds()
    assert 0.15 <= (hi - lo).max() <= 0.30
    assert abs(lo[2]) < 1e-9 and abs(lo[0] + hi[0]) < 1e-9 and abs(lo[1] + hi[1]) < 1e-9
    assert mesh.vertex_colors is not None and mesh.vertex_colors.dtype == np.uint8


@pytest.fixture(scope="module")
def dolls() -> dict[str, TriMesh]:
    return {kind: make_doll(kind) for kind in DOLL_KINDS}


@pytest.mark.parametrize("kind", DOLL_KINDS)
def test_doll_is_a_valid_template(dolls, kind):
    assert_valid_doll(dolls[kind])


@pytest.mark.parametrize("kind", DOLL_KINDS)
def test_doll_is_textured_and_tagged(dolls, kind):
    m = dolls[kind]
    c = m.vertex_colors.astype(float)
    assert c.std(axis=0).max() > 8.0, "texture too flat for image matching"
    lum = c @ [0.299, 0.587, 0.114]
    e = m.edges_unique()
    assert np.abs(lum[e[:, 0]] - lum[e[:, 1]]).mean() > 2.0, "no fine texture across edges"
    assert lum.min() < 80.0, "no dark eyes or nose"
    assert m.metadata["kind"] == kind and m.metadata["seed"] == 0
    assert m.metadata["generator_version"]
    assert m.vertex_normals is not None and m.vertex_normals.shape == m.vertices.shape


def test_same_seed_gives_identical_arrays(dolls):
    again = make_doll("rat", seed=0)
    ref = dolls["rat"]
    np.testing.assert_array_equal(again.vertices, ref.vertices)
    np.testing.assert_array_equal(again.faces, ref.faces)
    np.testing.assert_array_equal(again.vertex_colors, ref.vertex_colors)


@pytest.mark.parametrize(("kind", "target"), [("snake", 12500), ("rooster", 6000)])
def test_another_seed_is_still_valid_and_differs(dolls, kind, target):
    other = make_doll(kind, seed=12345, target_vertices=target)
    assert_valid_doll(other)
    assert other.metadata["seed"] == 12345
    aim = min(max(target, 6300), 12200)  # make_doll keeps clear of the budget's ends
    assert abs(other.n_vertices / aim - 1) < 0.12
    e0 = np.ptp(dolls[kind].vertices, axis=0)
    e1 = np.ptp(other.vertices, axis=0)
    assert np.abs(e1 / e0 - 1).max() > 1e-3


def _normalised(m: TriMesh) -> np.ndarray:
    return m.vertices / np.ptp(m.vertices, axis=0).max()


def test_kinds_differ_in_shape(dolls):
    pts = {k: _normalised(m) for k, m in dolls.items()}
    trees = {k: cKDTree(p) for k, p in pts.items()}
    worst = (np.inf, None)
    for i, a in enumerate(DOLL_KINDS):
        for b in DOLL_KINDS[i + 1:]:
            chamfer = 0.5 * (trees[b].query(pts[a])[0].mean() + trees[a].query(pts[b])[0].mean())
            worst = min(worst, (chamfer, (a, b)))
    assert worst[0] > 0.015, f"{worst[1]} too alike: Chamfer {worst[0]:.4f} of the size"


def test_unknown_kind_lists_the_kinds():
    with pytest.raises(ValueError, match="rat.*pig"):
        make_doll("unicorn")
    with pytest.raises(ValueError, match="dragon"):
        doll_info("cat")


def test_bad_arguments_are_refused():
    for bad in (2000, 13000):  # 13,000 vertices would need 25,996 faces
        with pytest.raises(ValueError, match="target_vertices"):
            make_doll("pig", target_vertices=bad)
    with pytest.raises(ValueError, match="seed"):
        make_doll("pig", seed=-1)


@pytest.mark.parametrize("kind", DOLL_KINDS)
def test_doll_info_documents_parts(kind):
    info = doll_info(kind)
    assert isinstance(info, DollInfo) and info.kind == kind
    assert info.description and len(info.parts) >= 4
    assert 0.15 <= info.size <= 0.30
    assert all(len(rgb) == 3 for rgb in info.colors.values())


def test_cross_check_with_topology_report(dolls):
    from hmdo_geom.mesh.topology import topology_report

    for kind, m in dolls.items():
        r = topology_report(m)
        assert r.n_components == 1 and r.is_watertight, kind
        assert r.genus == 0 and r.n_boundary_edges == 0 and r.n_nonmanifold_edges == 0, kind
        assert r.volume == pytest.approx(topology(m).volume, rel=1e-6), kind
