"""Closest points on a triangle mesh as (triangle, barycentric) pairs: correspondences between two meshes
of the same surface with different vertices (a template built from a scan and the synthetic truth), so that
a field on one (positions of a deformed copy, displacements) can be read at the other's vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmdo_geom.mesh.trimesh import TriMesh

__all__ = ["SurfaceCorrespondence", "closest_surface_points"]


@dataclass(frozen=True, kw_only=True, eq=False)
class SurfaceCorrespondence:
    """Query points attached to a mesh's surface.

    Attributes
    ----------
    triangles : (Q,) int64, the closest triangle of each query point
    barycentric : (Q, 3) float64, weights of that triangle's three vertices (rows sum to 1)
    distance : (Q,) float64, distance of each query point to the surface, in the mesh's units
    """

    triangles: np.ndarray
    barycentric: np.ndarray
    distance: np.ndarray

    def interpolate(self, mesh: TriMesh, values: np.ndarray | None = None) -> np.ndarray:
        """A per-vertex field of ``mesh`` (default: its vertices) read at the query points.

        Parameters
        ----------
        mesh : TriMesh with the faces the correspondence was made on (any vertex positions: a deformed copy)
        values : (V, D) per-vertex values, optional

        Returns
        -------
        (Q, D) float64
        """
        v = mesh.vertices if values is None else np.asarray(values, np.float64)
        if len(v) != mesh.n_vertices:
            raise ValueError(f"values: expected {mesh.n_vertices} rows (one per vertex), got {len(v)}")
        tri = mesh.faces[self.triangles]
        return np.einsum("qk,qkd->qd", self.barycentric, v[tri])


def closest_surface_points(mesh: TriMesh, points: np.ndarray) -> SurfaceCorrespondence:
    """The closest point on ``mesh`` to each of ``points`` (Open3D's Embree BVH).

    Parameters
    ----------
    mesh : TriMesh
    points : (Q, 3) float64, in the mesh's frame and units

    Returns
    -------
    SurfaceCorrespondence (barycentric weights recomputed in float64 from the closest points)
    """
    import open3d as o3d

    from hmdo_geom.mesh.rays import build_scene

    q = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
    if not len(q):
        return SurfaceCorrespondence(triangles=np.zeros(0, np.int64), barycentric=np.zeros((0, 3)),
                                     distance=np.zeros(0))
    scene = build_scene([mesh])
    res = scene.compute_closest_points(o3d.core.Tensor.from_numpy(q.astype(np.float32)))
    tri = res["primitive_ids"].numpy().astype(np.int64)
    p = res["points"].numpy().astype(np.float64)
    a, b, c = (mesh.vertices[mesh.faces[tri, i]] for i in range(3))
    # barycentric of p in its triangle, in float64 (clipped to the triangle: p lies on it up to float32)
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) > 0, d00 * d11 - d01 * d01, 1.0)
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1.0 - w1 - w2, w1, w2], axis=1), 0.0, 1.0)
    bary /= np.maximum(bary.sum(1, keepdims=True), 1e-300)
    on_surface = np.einsum("qk,qkd->qd", bary, np.stack([a, b, c], axis=1))
    return SurfaceCorrespondence(triangles=tri, barycentric=bary, distance=np.linalg.norm(q - on_surface, axis=1))
