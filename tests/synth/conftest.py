"""Fixtures of the synthetic-world tests: a UV sphere factory and an independent inside-depth check."""

import numpy as np
import open3d as o3d
import pytest

from hmdo_geom.mesh.trimesh import TriMesh


def _sphere(radius: float, center, resolution: int = 30) -> TriMesh:
    m = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=resolution)
    return TriMesh(vertices=np.asarray(m.vertices) + np.asarray(center), faces=np.asarray(m.triangles))


def _depth_inside(points: np.ndarray, mesh: TriMesh) -> float:
    """Deepest point of ``points`` inside the closed ``mesh`` (metres, 0 if none), an independent check."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    sd = scene.compute_signed_distance(o3d.core.Tensor(points.astype(np.float32)), nsamples=5).numpy()
    return float(max(0.0, -sd.min()))


@pytest.fixture(scope="session")
def uv_sphere():
    """``uv_sphere(radius, center, resolution=30)``: an Open3D UV sphere as a TriMesh (metres)."""
    return _sphere


@pytest.fixture(scope="session")
def depth_inside():
    """``depth_inside(points, mesh)``: deepest of ``points`` inside the closed ``mesh`` (metres, 0 if none)."""
    return _depth_inside
