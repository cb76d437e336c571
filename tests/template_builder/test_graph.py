"""Deformation graph: coverage, Sumner weights, connectivity, npz round trip, embedded deformation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from hmdo_geom.mesh.trimesh import TriMesh
from template_builder.graph import DeformationGraph, GraphOptions, build_deformation_graph


def sphere(n: int = 3) -> TriMesh:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_icosahedron(radius=0.1)
    m = m.subdivide_loop(number_of_iterations=n)
    v = np.asarray(m.vertices)
    v = 0.1 * v / np.linalg.norm(v, axis=1, keepdims=True)
    return TriMesh(vertices=v, faces=np.asarray(m.triangles, dtype=np.int64))


def test_graph_weights_and_coverage():
    mesh = sphere()
    g = build_deformation_graph(mesh, GraphOptions(n_nodes=60, k=4))
    n = len(mesh.vertices)
    assert g.nodes.shape == (60, 3) and g.vertex_nodes.shape == (n, 4) and g.vertex_weights.shape == (n, 4)
    assert len(np.unique(g.node_vertex)) == 60
    np.testing.assert_allclose(g.vertex_weights.sum(axis=1), 1.0, atol=1e-12)
    assert (g.vertex_weights >= 0).all()
    # Nearest node first gets the largest weight (w decreases with distance).
    assert (np.diff(g.vertex_weights, axis=1) <= 1e-12).all()
    # Uniform coverage: 60 nodes on a sphere of area 0.126 m² -> spacing ~ sqrt(A / 60) ~ 4.6 cm.
    d = np.linalg.norm(mesh.vertices - g.nodes[g.vertex_nodes[:, 0]], axis=1)
    assert d.max() < 0.05
    assert g.node_radius.min() > 0.01
    adj = coo_matrix((np.ones(len(g.edges)), (g.edges[:, 0], g.edges[:, 1])), shape=(60, 60))
    assert connected_components(adj, directed=False)[0] == 1


def test_npz_roundtrip_and_apply(tmp_path):
    mesh = sphere(2)
    g = build_deformation_graph(mesh, GraphOptions(n_nodes=30))
    path = tmp_path / "graph.npz"
    np.savez(path, **g.to_npz_dict())
    g2 = DeformationGraph.from_npz(path)
    np.testing.assert_array_equal(g2.vertex_nodes, g.vertex_nodes)
    m = len(g.nodes)
    eye = np.repeat(np.eye(3)[None], m, axis=0)
    np.testing.assert_allclose(g.apply(eye, np.zeros((m, 3)), mesh.vertices), mesh.vertices, atol=1e-12)
    shift = np.array([0.01, -0.02, 0.03])
    np.testing.assert_allclose(g.apply(eye, np.tile(shift, (m, 1)), mesh.vertices), mesh.vertices + shift,
                               atol=1e-12)
    # A global rotation about the origin applied at every node rotates the whole mesh rigidly.
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    t = g.nodes @ R.T - g.nodes  # R g_j + t_j = R g_j  => t_j = R g_j - g_j
    np.testing.assert_allclose(g.apply(np.repeat(R[None], m, axis=0), t, mesh.vertices), mesh.vertices @ R.T,
                               atol=1e-12)


def test_bad_options():
    with pytest.raises(ValueError, match="n_nodes"):
        GraphOptions(n_nodes=3, k=4)
