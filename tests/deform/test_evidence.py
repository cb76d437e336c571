"""The deformation never moves the object farther than the tracked hand's evidence supports."""

import numpy as np
import pytest

from hmdo_geom.deform.graph import EmbeddedDeformation, identity_params
from hmdo_geom.deform.solver import DeformResult
from hmdo_geom.deform.track import bound_by_evidence
from hmdo_geom.mesh.primitives import icosphere
from hmdo_geom.transforms import rotvec_to_matrix
from template_builder.graph import GraphOptions, build_deformation_graph


def _result(V, R, t):
    return DeformResult(vertices=V, vertices_object=(V - t) @ R, params=np.zeros((4, 12)), energies={},
                        energies_initial={}, n_iterations=3, seconds=0.1, reason="converged")


def test_overshoot_is_scaled_back_to_reach_plus_margin():
    rng = np.random.default_rng(0)
    R, t = rotvec_to_matrix(np.array([0.2, -0.1, 0.4])), np.array([0.1, 0.0, 0.05])
    rest = rng.normal(0.0, 0.03, (200, 3))
    rigid = rest @ R.T + t
    D = np.zeros_like(rigid)
    D[:20] = rng.normal(0.0, 1.0, (20, 3))
    D *= 0.020 / np.linalg.norm(D, axis=1).max()  # a dent of 20 mm
    res, rec = bound_by_evidence(_result(rigid + D, R, t), rigid, (R, t), reach_mm=6.0, margin_mm=5.0)
    assert rec["clamped"] and rec["max_displacement_mm"] == pytest.approx(20.0)
    assert rec["allowed_mm"] == pytest.approx(11.0)
    moved = np.linalg.norm(res.vertices - rigid, axis=1)
    assert moved.max() * 1e3 == pytest.approx(11.0)
    # the same field, uniformly scaled: the dent keeps its shape and the untouched vertices stay put
    np.testing.assert_allclose(res.vertices - rigid, D * (11.0 / 20.0), atol=1e-12)
    np.testing.assert_allclose(res.vertices_object, (res.vertices - t) @ R, atol=1e-12)


def test_bounded_parameters_give_the_bounded_vertices():
    """The next frame warm-starts from the parameters: they must be the bounded state, not the overshoot."""
    mesh = icosphere(0.05, 3)
    model = EmbeddedDeformation.from_graph(mesh, build_deformation_graph(mesh, GraphOptions(n_nodes=60, seed=0)))
    rng = np.random.default_rng(3)
    x = identity_params(model.n_nodes) + rng.normal(0.0, 0.02, (model.n_nodes, 12))
    V = model.apply(x)
    R, t = rotvec_to_matrix(np.array([0.3, 0.1, -0.2])), np.array([0.0, 0.1, 0.3])
    rigid = mesh.vertices @ R.T + t
    over = DeformResult(vertices=V @ R.T + t, vertices_object=V, params=x, energies={}, energies_initial={},
                        n_iterations=3, seconds=0.1, reason="converged")
    reach = 0.3 * np.linalg.norm(V - mesh.vertices, axis=1).max() * 1e3
    res, rec = bound_by_evidence(over, rigid, (R, t), reach_mm=reach, margin_mm=0.0)
    assert rec["clamped"] and 0.2 < rec["scale"] < 0.4
    np.testing.assert_allclose(model.apply(res.params), res.vertices_object, atol=1e-12)
    assert not np.allclose(res.params, x)


def test_supported_deformation_is_left_alone():
    R, t = np.eye(3), np.zeros(3)
    rigid = np.random.default_rng(1).normal(0.0, 0.03, (50, 3))
    V = rigid.copy()
    V[0, 2] += 0.009
    before = _result(V, R, t)
    res, rec = bound_by_evidence(before, rigid, (R, t), reach_mm=6.0, margin_mm=5.0)
    assert res is before and not rec["clamped"] and rec["scale"] == 1.0
