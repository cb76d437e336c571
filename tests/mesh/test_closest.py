"""Closest-point correspondences between two meshes of one surface (hmdo_geom.mesh.closest)."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.mesh.closest import closest_surface_points
from hmdo_geom.mesh.primitives import box, icosphere


def test_points_on_the_surface_interpolate_exactly_and_affine_fields_follow():
    mesh = icosphere(0.05, 2)
    rng = np.random.default_rng(0)
    f = rng.integers(mesh.n_faces, size=200)
    w = rng.dirichlet(np.ones(3), size=200)
    pts = np.einsum("qk,qkd->qd", w, mesh.vertices[mesh.faces[f]])
    corr = closest_surface_points(mesh, pts)
    assert np.allclose(corr.barycentric.sum(1), 1.0)
    assert corr.distance.max() < 1e-6  # float32 BVH, float64 barycentric
    assert np.allclose(corr.interpolate(mesh), pts, atol=1e-6)
    # an affine map of the mesh moves the attached points by the same map
    A, b = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.0, 0.0, 1.3]]), np.array([0.01, -0.02, 0.3])
    moved = mesh.copy_with(vertices=mesh.vertices @ A.T + b, vertex_normals=None)
    assert np.allclose(corr.interpolate(moved), pts @ A.T + b, atol=1e-6)


def test_distance_to_a_box_face_and_bad_values():
    cube = box((0.2, 0.2, 0.2))
    corr = closest_surface_points(cube, np.array([[0.0, 0.0, 0.15], [0.0, 0.0, 0.0]]))
    assert corr.distance == pytest.approx([0.05, 0.1], abs=1e-6)
    with pytest.raises(ValueError, match="one per vertex"):
        corr.interpolate(cube, np.zeros((3, 1)))
    assert closest_surface_points(cube, np.zeros((0, 3))).triangles.shape == (0,)
