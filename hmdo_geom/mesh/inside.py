"""Inside/outside tests against a closed triangle mesh.

:class:`InsideTester` caches an Open3D ``RaycastingScene`` (an Embree BVH) and answers
:meth:`InsideTester.contains` by ray parity (``RaycastingScene.compute_occupancy``, a vote over
``nsamples`` rays per point). :func:`contains` is the one-shot form.

Why ray parity and not libigl's fast winding number: libigl's Python binding exposes the fast
winding number's precomputation only for oriented *point clouds* (``fast_winding_number_precompute``),
not for triangle meshes; the triangle version (``igl.fast_winding_number(V, F, Q)``) rebuilds its
hierarchy on every call. Measured on the project's 2-core machine with 200k query points at ±2 mm
from a 0.1 m sphere (19k triangles), and 200k points around a 0.1 m cube (12 triangles, including a
grid aligned with its faces, 1 mm or more from them):

==============================================  ========  ========  ===========================
method                                          sphere    cube      wrong answers
==============================================  ========  ========  ===========================
Open3D ``compute_occupancy``, nsamples=1        0.05 s    0.014 s   0
Open3D ``compute_occupancy``, nsamples=3        0.12 s    0.037 s   0
Open3D ``compute_signed_distance`` (its sign)   0.22 s    0.11 s    0
igl ``fast_winding_number`` (triangles)         0.61 s    0.12 s    0
igl ``fast_winding_number`` (points, cached)    2.0 s     0.06 s    3,784 on the cube
igl ``winding_number`` (exact)                  3.3 s     0.01 s    0
==============================================  ========  ========  ===========================

Ray parity is therefore kept for :meth:`~InsideTester.contains`; :meth:`~InsideTester.winding_number`
uses libigl's triangle fast winding number, which is slower but also meaningful for meshes with holes
or self-intersections (≈ 1 inside, ≈ 0 outside, fractional near a hole).

Both tests are meant for **closed** (watertight) meshes: on an open mesh ray parity depends on
which way the rays leave. An open mesh is reported once through ``logging`` (warning).
"""

from __future__ import annotations

import logging

import igl
import numpy as np
import open3d as o3d

from hmdo_geom.mesh.rays import build_scene
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

__all__ = ["InsideTester", "contains"]


def _boundary_edge_count(faces: np.ndarray) -> int:
    """Number of undirected edges used by exactly one face (0 for a closed mesh)."""
    if len(faces) == 0:
        return 0
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum())


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points)
    if p.ndim == 0 or p.shape[-1] != 3 or p.dtype.kind not in "fiu":
        raise ValueError(
            f"points: expected a real array of shape (..., 3), got shape {p.shape} dtype {p.dtype}"
        )
    return p


class InsideTester:
    """Point-in-mesh tests against one closed mesh, with its BVH built once.

    Parameters
    ----------
    mesh : TriMesh
        A closed (watertight), consistently oriented mesh; vertices in metres, in the frame the
        query points are given in.
    nsamples : int
        Odd number of ray-parity votes per point (1 is fastest; 3, the default, survives rays that
        graze an edge or vertex).
    nthreads : int
        Threads Open3D may use (0: all).
    """

    def __init__(self, mesh: TriMesh, *, nsamples: int = 3, nthreads: int = 0) -> None:
        if not isinstance(mesh, TriMesh):
            raise ValueError(f"mesh: expected a TriMesh, got {type(mesh).__name__}")
        if nsamples < 1 or nsamples % 2 != 1:
            raise ValueError(f"nsamples: expected an odd integer >= 1, got {nsamples}")
        if mesh.n_faces == 0:
            raise ValueError("mesh: expected a closed mesh, got one with no faces")
        n_open = _boundary_edge_count(mesh.faces)
        if n_open:
            logger.warning(
                "InsideTester: mesh is not closed (%d boundary edges); inside tests may be wrong near holes",
                n_open,
            )
        self._mesh = mesh
        self._nsamples = int(nsamples)
        self._nthreads = int(nthreads)
        self._scene = build_scene([mesh], nthreads=nthreads)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point is inside the mesh.

        Parameters
        ----------
        points : (..., 3) float32 or float64, metres, mesh frame

        Returns
        -------
        inside : (...) bool
            Points within float32 precision (~1e-7 of the mesh's scale) of the surface may go either way.
        """
        p = _as_points(points)
        lead = p.shape[:-1]
        q = np.ascontiguousarray(p.reshape(-1, 3), dtype=np.float32)
        occ = self._scene.compute_occupancy(
            o3d.core.Tensor.from_numpy(q), nthreads=self._nthreads, nsamples=self._nsamples
        )
        return (occ.numpy() > 0.5).reshape(lead)

    def winding_number(self, points: np.ndarray) -> np.ndarray:
        """Generalised winding number of the mesh at each point (libigl's fast winding number).

        Parameters
        ----------
        points : (..., 3) float, metres, mesh frame

        Returns
        -------
        w : (...) float64
            ≈ 1 inside and ≈ 0 outside a closed, outward-oriented mesh (≈ -1 inside if inward).
        """
        p = _as_points(points)
        lead = p.shape[:-1]
        q = np.ascontiguousarray(p.reshape(-1, 3), dtype=np.float64)
        if len(q) == 0:
            return np.zeros(lead)
        return igl.fast_winding_number(self._mesh.vertices, self._mesh.faces, q).reshape(lead)


def contains(mesh: TriMesh, points: np.ndarray, *, nsamples: int = 3) -> np.ndarray:
    """One-shot :meth:`InsideTester.contains` (builds and discards the BVH).

    Parameters
    ----------
    mesh : TriMesh, closed, metres
    points : (..., 3) float, metres, mesh frame

    Returns
    -------
    inside : (...) bool
    """
    return InsideTester(mesh, nsamples=nsamples).contains(points)
