"""Embedded-deformation model (Eq. 7): linear map, analytic sparse Jacobian, graph checks."""

import numpy as np
import pytest

from hmdo_geom.deform.graph import EmbeddedDeformation, check_graph, identity_params
from hmdo_geom.mesh.primitives import icosphere
from template_builder.graph import GraphOptions, build_deformation_graph


@pytest.fixture(scope="module")
def sphere_model():
    mesh = icosphere(0.05, 3)
    graph = build_deformation_graph(mesh, GraphOptions(n_nodes=40, seed=0))
    return mesh, graph, EmbeddedDeformation.from_graph(mesh, graph)


def test_identity_reproduces_template(sphere_model):
    mesh, _, m = sphere_model
    x = identity_params(m.n_nodes)
    np.testing.assert_allclose(m.apply(x), mesh.vertices, atol=1e-14)
    np.testing.assert_allclose(m.apply_linear(x), mesh.vertices, atol=1e-14)
    assert np.abs(m.node_predictions(x)).max() < 1e-15


def test_apply_matches_template_builder_and_sparse_form(sphere_model):
    mesh, graph, m = sphere_model
    rng = np.random.default_rng(1)
    x = identity_params(m.n_nodes) + rng.normal(0, 0.05, (m.n_nodes, 12))
    V = m.apply(x)
    np.testing.assert_allclose(m.apply_linear(x), V, atol=1e-13)
    # the graph's own apply (rotations slot) is the same blend for the same A, t
    np.testing.assert_allclose(graph.apply(x[:, :9].reshape(-1, 3, 3), x[:, 9:], mesh.vertices), V, atol=1e-13)


def test_jacobian_matches_finite_differences(sphere_model):
    _, _, m = sphere_model
    rng = np.random.default_rng(2)
    x = identity_params(m.n_nodes) + rng.normal(0, 0.1, (m.n_nodes, 12))
    J = m.jacobian.toarray()
    h = 1e-6
    for j in rng.choice(m.n_params, 40, replace=False):
        e = np.zeros(m.n_params)
        e[j] = h
        fd = (m.apply((x.ravel() + e).reshape(x.shape)) - m.apply((x.ravel() - e).reshape(x.shape))).ravel() / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, atol=1e-8)
    # 16 non-zeros per row for k = 4 (4 nodes x (3 entries of A's row + 1 of t))
    assert m.jacobian.nnz == 3 * m.n_vertices * 4 * 4


def test_global_affine_is_exact(sphere_model):
    mesh, _, m = sphere_model
    A0 = np.array([[1.1, 0.2, 0.0], [-0.1, 0.9, 0.05], [0.0, 0.1, 1.2]])
    t0 = np.array([0.01, -0.02, 0.03])
    x = np.concatenate([np.tile(A0.ravel(), (m.n_nodes, 1)), m.nodes @ A0.T + t0 - m.nodes], axis=1)
    np.testing.assert_allclose(m.apply(x), mesh.vertices @ A0.T + t0, atol=1e-14)
    assert np.abs(m.node_predictions(x)).max() < 1e-15  # E_reg vanishes for one affine map


def test_graph_of_another_mesh_is_refused(sphere_model):
    mesh, graph, _ = sphere_model
    other = icosphere(0.05, 2)
    with pytest.raises(ValueError, match="vertex_nodes has shape"):
        check_graph(other, graph, source="graph.npz")
    moved = mesh.copy_with(vertices=mesh.vertices * 1.5)
    with pytest.raises(ValueError, match="another mesh"):
        EmbeddedDeformation.from_graph(moved, graph, source="graph.npz")
    with pytest.raises(ValueError, match="params: expected shape"):
        EmbeddedDeformation.from_graph(mesh, graph).apply(np.zeros((3, 12)))
