"""Heat-method geodesics on a 0.1 m sphere against great-circle distances."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.mesh.geodesics import HeatGeodesicSolver, heat_geodesic_distance
from hmdo_geom.mesh.primitives import icosphere
from hmdo_geom.mesh.trimesh import TriMesh

R_SPHERE = 0.1


def great_circle(mesh: TriMesh, sources) -> np.ndarray:
    """(N,) distance along the sphere from each vertex to the nearest source vertex, metres."""
    u = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    cos = np.clip(u @ u[np.atleast_1d(sources)].T, -1.0, 1.0)
    return R_SPHERE * np.min(np.arccos(cos), axis=1)


@pytest.fixture(scope="module")
def sphere() -> TriMesh:
    mesh = icosphere(R_SPHERE, 5)
    assert mesh.n_vertices == 10242
    return mesh


@pytest.fixture(scope="module")
def solver(sphere) -> HeatGeodesicSolver:
    return HeatGeodesicSolver(sphere)


@pytest.mark.parametrize("source", [17, 4000, 10241])
def test_single_source_matches_great_circle(sphere, solver, source):
    d = solver.distance(source)
    assert d.shape == (sphere.n_vertices,) and d.dtype == np.float64
    gt = great_circle(sphere, source)
    assert d[source] == pytest.approx(0.0, abs=1e-9)
    # away from the source and from its antipode (0.2 rad, 20 mm, from either)
    band = (gt > 0.2 * R_SPHERE) & (gt < (np.pi - 0.2) * R_SPHERE)
    rel = np.abs(d - gt)[band] / gt[band]
    assert rel.mean() < 0.02  # measured 0.7 %
    assert rel.max() < 0.05  # measured 2.1 %
    # everywhere, the absolute error stays within a few millimetres
    assert np.abs(d - gt).max() < 0.005
    assert d.max() == pytest.approx(np.pi * R_SPHERE, rel=0.05)


def test_several_sources_give_nearest(sphere, solver):
    sources = [3, 900, 7000]
    d = solver.distance(sources)
    gt = great_circle(sphere, sources)
    assert np.all(d >= 0)
    assert np.all(d[sources] < 0.001)
    far = gt > 0.2 * R_SPHERE
    rel = np.abs(d - gt)[far] / gt[far]
    assert rel.mean() < 0.02  # measured 0.9 %
    # duplicates and array input are accepted
    np.testing.assert_array_equal(solver.distance(np.array([7000, 3, 900, 3])), d)


def test_diffusion_time(sphere, solver):
    edges = sphere.edges_unique()
    h = np.linalg.norm(sphere.vertices[edges[:, 0]] - sphere.vertices[edges[:, 1]], axis=1).mean()
    gt = great_circle(sphere, 17)
    band = (gt > 0.2 * R_SPHERE) & (gt < (np.pi - 0.2) * R_SPHERE)
    d_default = solver.distance(17)
    d_h2 = HeatGeodesicSolver(sphere, t=h * h).distance(17)
    np.testing.assert_allclose(d_h2, d_default, atol=2e-4)  # the default is t = h² (mean edge)
    d_smooth = HeatGeodesicSolver(sphere, t=10 * h * h).distance(17)
    assert np.mean(np.abs(d_smooth - gt)[band] / gt[band]) < 0.02


def test_one_shot_matches_solver(sphere, solver):
    np.testing.assert_allclose(heat_geodesic_distance(sphere, 123), solver.distance(123), atol=1e-12)


def test_small_mesh_and_bad_input():
    mesh = icosphere(R_SPHERE, 2)
    with pytest.raises(ValueError, match="referenced by no face"):
        HeatGeodesicSolver(mesh.copy_with(vertices=np.vstack([mesh.vertices, [[1.0, 1.0, 1.0]]])))
    with pytest.raises(ValueError, match="t:"):
        HeatGeodesicSolver(mesh, t=-1.0)
    with pytest.raises(ValueError, match="faces"):
        HeatGeodesicSolver(mesh.copy_with(faces=np.zeros((0, 3), dtype=np.int64)))
    solver = HeatGeodesicSolver(mesh)
    with pytest.raises(ValueError, match=r"sources: expected vertex indices in \[0, 162\)"):
        solver.distance(162)
    with pytest.raises(ValueError, match="sources"):
        solver.distance([])
    with pytest.raises(ValueError, match="sources"):
        solver.distance(1.5)
