"""Analytic test shapes as TriMesh: icospheres and boxes (outward, counter-clockwise faces)."""

from __future__ import annotations

import numpy as np

from hmdo_geom.mesh.trimesh import TriMesh


def icosphere(radius: float, level: int, center: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> TriMesh:
    """An icosahedron subdivided ``level`` times (each triangle into four), projected onto a sphere.

    Parameters
    ----------
    radius : float, metres
    level : int >= 0; level L has 10 · 4^L + 2 vertices (level 4: 2,562; level 5: 10,242)
    center : (3,) metres

    Returns
    -------
    TriMesh, watertight, genus 0, outward faces.
    """
    import open3d as o3d

    if radius <= 0 or level < 0:
        raise ValueError(f"icosphere: expected radius > 0 and level >= 0, got {radius}, {level}")
    m = o3d.geometry.TriangleMesh.create_icosahedron(1.0).subdivide_midpoint(int(level))
    v = np.asarray(m.vertices)
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * radius + np.asarray(center, dtype=np.float64)
    return TriMesh(vertices=v, faces=np.asarray(m.triangles))


def box(extents: tuple[float, float, float], center: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> TriMesh:
    """An axis-aligned box of ``extents`` (metres) centred at ``center``: 8 vertices, 12 outward faces."""
    e = np.asarray(extents, dtype=np.float64)
    if e.shape != (3,) or np.any(e <= 0):
        raise ValueError(f"box: extents: expected three positive lengths, got {extents}")
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=np.float64)
    v = (corners - 0.5) * e + np.asarray(center, dtype=np.float64)
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    faces = [[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads]
    return TriMesh(vertices=v, faces=faces)
