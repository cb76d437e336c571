"""Geodesic distances on a triangle mesh by the heat method (Crane et al. 2013, through libigl).

:class:`HeatGeodesicSolver` factorises the two sparse systems once per template
(``igl.heat_geodesics_precompute``); each :meth:`~HeatGeodesicSolver.distance` query is then two
back-substitutions (``igl.heat_geodesics_solve``). :func:`heat_geodesic_distance` is the one-shot
form.

Accuracy measured against great-circle distances on a 0.1 m sphere (icosphere, 10,242 vertices,
libigl's default ``t = h²``), over four sources: mean relative error 0.6–0.8 %, worst 2.2 %, over the
vertices at least 0.2 rad from the source and from its antipode; absolute error at most 2.7 mm
anywhere (on a 9,662-vertex UV sphere: 0.5 % mean, 4.3 % worst).
The error grows near the source (within a few edge lengths) and at the antipode, where the heat
method smooths the distance's kink. ``t`` trades smoothing for detail: on that sphere ``t = 10 h²``
gave 0.3 % mean error and ``t = 0.1 h²`` 2.7 % (small ``t`` turns noisy); on a bumpy or noisy
template a larger ``t`` also rounds off its small features.

Setup costs about 0.2 s for 10k vertices on the project's 2-core machine; a query about 4 ms.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence

import igl
import numpy as np

from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

__all__ = ["HeatGeodesicSolver", "heat_geodesic_distance"]


class HeatGeodesicSolver:
    """Heat-method geodesic distances on one mesh, with the factorisations cached.

    Parameters
    ----------
    mesh : TriMesh
        Vertices in metres; every vertex must be used by a face (libigl's Laplacian is singular on
        unreferenced vertices). A manifold, connected mesh is expected: vertices in another
        component than the sources get meaningless distances.
    t : float, optional, m²
        Heat-diffusion time. Default: libigl's ``h²`` with ``h`` the mean edge length.
    intrinsic_delaunay : bool
        Build the Laplacian on the intrinsic Delaunay triangulation (more robust on meshes with
        obtuse or sliver triangles; no change on well-shaped ones).

    Raises
    ------
    ValueError
        If the mesh has no faces, unreferenced vertices, or ``t`` is not positive.
    """

    def __init__(self, mesh: TriMesh, *, t: float | None = None, intrinsic_delaunay: bool = False) -> None:
        if not isinstance(mesh, TriMesh):
            raise ValueError(f"mesh: expected a TriMesh, got {type(mesh).__name__}")
        if mesh.n_faces == 0:
            raise ValueError(f"mesh: expected faces of shape (F, 3) with F > 0, got {mesh.faces.shape}")
        used = np.bincount(mesh.faces.ravel(), minlength=mesh.n_vertices)
        unused = np.flatnonzero(used == 0)
        if unused.size:
            raise ValueError(
                f"mesh: {unused.size} of {mesh.n_vertices} vertices are referenced by no face "
                f"(first: {unused[:5].tolist()}); the heat method needs every vertex in a face. "
                "Remove them, or solve on the used vertices and map back."
            )
        if t is not None and not (np.isfinite(t) and t > 0):
            raise ValueError(f"t: expected a positive diffusion time in m², got {t}")
        self._n = mesh.n_vertices
        self._data = igl.HeatGeodesicsData()
        self._data.use_intrinsic_delaunay = bool(intrinsic_delaunay)
        t0 = time.perf_counter()
        if t is None:
            igl.heat_geodesics_precompute(mesh.vertices, mesh.faces, self._data)
        else:
            igl.heat_geodesics_precompute(mesh.vertices, mesh.faces, float(t), self._data)
        logger.debug(
            "heat geodesics precompute: %d vertices in %.3f s", mesh.n_vertices, time.perf_counter() - t0
        )

    @property
    def n_vertices(self) -> int:
        return self._n

    def distance(self, sources: int | Sequence[int] | np.ndarray) -> np.ndarray:
        """Geodesic distance from every vertex to the nearest source vertex.

        Parameters
        ----------
        sources : int or (S,) int
            Source vertex indices (duplicates allowed).

        Returns
        -------
        distance : (N,) float64, metres, >= 0
            0 at a single source. With several sources libigl fixes the solution's free constant by
            the mean over the sources, so they read slightly off 0 (±0.7 mm for three sources on the
            0.1 m test sphere); negative values are clipped to 0. Mean relative error on that sphere:
            0.6 % for two sources, 0.9 % for three, worst near the ridges where two fronts meet.
        """
        src = np.unique(np.atleast_1d(np.asarray(sources)))
        if src.ndim != 1 or src.size == 0 or src.dtype.kind not in "iu":
            raise ValueError(
                f"sources: expected a vertex index or a non-empty (S,) int array, "
                f"got shape {np.shape(sources)} dtype {np.asarray(sources).dtype}"
            )
        if src[0] < 0 or src[-1] >= self._n:
            raise ValueError(f"sources: expected vertex indices in [0, {self._n}), got [{src[0]}, {src[-1]}]")
        d = igl.heat_geodesics_solve(self._data, src.astype(np.int64))
        return np.maximum(np.asarray(d, dtype=np.float64), 0.0)


def heat_geodesic_distance(
    mesh: TriMesh, sources: int | Sequence[int] | np.ndarray, *, t: float | None = None
) -> np.ndarray:
    """One-shot :meth:`HeatGeodesicSolver.distance` (factorises and discards; keep a solver to reuse).

    Parameters
    ----------
    mesh : TriMesh, metres
    sources : int or (S,) int, vertex indices
    t : float, optional, m², heat-diffusion time (default ``h²``)

    Returns
    -------
    distance : (N,) float64, metres
    """
    return HeatGeodesicSolver(mesh, t=t).distance(sources)
