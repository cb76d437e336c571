"""Isotropic remeshing to a vertex count, and the closed genus-0 check used by the shape generators.

Shared by the procedural dolls (:mod:`hmdo_geom.synth.dolls`) and the hand surface
(:mod:`hmdo_geom.hand.surface`), which both extract a marching-cubes surface from a signed distance
field (:mod:`hmdo_geom.mesh.sdf`) and then remesh and verify it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pymeshlab
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class RemeshOptions:
    """Knobs of :func:`remesh_to_vertex_count`.

    Attributes
    ----------
    iterations : int, pymeshlab isotropic explicit remeshing iterations per attempt
    vertex_tolerance : float, accepted relative deviation of the vertex count before another attempt
    polish_below_deg : float, degrees; smallest triangle angle below which two polishing passes run
    aim_range : (int, int), the target is clamped into this range (clear of a budget's ends)
    accept_range : (int, int), vertex counts an attempt must land in to be accepted early
    """

    iterations: int = 5
    vertex_tolerance: float = 0.08
    polish_below_deg: float = 15.0
    aim_range: tuple[int, int] = (6300, 12200)
    accept_range: tuple[int, int] = (6150, 12350)

def remesh_to_vertex_count(V: np.ndarray, F: np.ndarray, target: int, opts: RemeshOptions | None = None
                           ) -> tuple[np.ndarray, np.ndarray, float]:
    """Isotropic remeshing of a closed surface to about ``target`` vertices.

    Parameters
    ----------
    V : (N, 3) float64, metres; F : (M, 3) int
    target : int, wanted vertex count (clamped into ``opts.aim_range``)

    Returns
    -------
    V : (N', 3) float64, F : (M', 3) int64, edge : float, the target edge length used (metres)
    """
    opts = opts or RemeshOptions()
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    area = float(ms.get_geometric_measures()["surface_area"])
    # a closed mesh of equilateral triangles of edge L has F = 2V and area F * sqrt(3)/4 * L^2; the
    # remesher's edges come out a little longer on average, hence the 0.97
    aim = min(max(target, opts.aim_range[0]), opts.aim_range[1])  # polishing moves V a little
    edge = 0.97 * float(np.sqrt(2.0 * area / (np.sqrt(3.0) * aim)))
    cur = ms.current_mesh()
    V0, F0 = np.array(cur.vertex_matrix()), np.array(cur.face_matrix())
    for attempt in range(3):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V0, face_matrix=F0))
        ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(edge),
                                                iterations=opts.iterations, featuredeg=180.0,
                                                checksurfdist=False)
        nv = ms.current_mesh().vertex_number()
        close = abs(nv / aim - 1.0) <= opts.vertex_tolerance
        if (close and opts.accept_range[0] <= nv <= opts.accept_range[1]) or attempt == 2:
            break
        logger.debug("remesh attempt %d: %d vertices for %d wanted", attempt, nv, aim)
        edge *= float(np.sqrt(nv / aim))
    for _ in range(2):  # an occasional sliver (thin curved parts) goes away with a couple more iterations
        cur = ms.current_mesh()
        if min_angle_deg(cur.vertex_matrix(), cur.face_matrix()).min() >= opts.polish_below_deg:
            break
        ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(edge), iterations=2,
                                                featuredeg=180.0, checksurfdist=False)
    ms.meshing_remove_unreferenced_vertices()
    out = ms.current_mesh()
    return (np.asarray(out.vertex_matrix(), dtype=np.float64), np.asarray(out.face_matrix(), dtype=np.int64),
            edge)


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Signed enclosed volume (m³) by the divergence theorem; positive for outward faces."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def closed_genus0_problem(V: np.ndarray, F: np.ndarray) -> str | None:
    """Why ``(V, F)`` is not a closed, oriented, 2-manifold genus-0 single component (None if it is)."""
    nv, nf = len(V), len(F)
    if nf == 0:
        return "no faces"
    if np.any((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])):
        return "faces with repeated vertices"
    if len(np.unique(F)) != nv:
        return f"{nv - len(np.unique(F))} unreferenced vertices"
    he = F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # half-edge h belongs to face h // 3
    key = he[:, 0] * nv + he[:, 1]
    order = np.argsort(key)
    if np.any(np.diff(key[order]) == 0):
        return "a directed edge used twice (inconsistent orientation or non-manifold edge)"
    twin_key = he[:, 1] * nv + he[:, 0]
    pos = np.searchsorted(key[order], twin_key)
    pos = np.minimum(pos, len(key) - 1)
    has_twin = key[order][pos] == twin_key
    if not np.all(has_twin):
        return f"{int((~has_twin).sum())} boundary half-edges (not watertight)"
    twin = order[pos]
    n_edges = len(he) // 2
    # fans: corner (face, vertex) graph; corners around a vertex joined across shared edges
    corner_from = np.arange(3 * nf)
    corner_at_twin_end = 3 * (twin // 3) + (twin % 3 + 1) % 3
    g = coo_matrix((np.ones(3 * nf), (corner_from, corner_at_twin_end)), shape=(3 * nf, 3 * nf))
    n_fans, _ = connected_components(g, directed=False)
    if n_fans != nv:
        return f"{n_fans - nv} non-manifold vertices"
    adj = coo_matrix((np.ones(len(he)), (he[:, 0], he[:, 1])), shape=(nv, nv))
    n_comp, _ = connected_components(adj, directed=False)
    if n_comp != 1:
        return f"{n_comp} connected components"
    chi = nv - n_edges + nf
    if chi != 2:
        return f"Euler characteristic {chi} (genus {(2 - chi) / 2:g}), expected 2 (genus 0)"
    if signed_volume(V, F) <= 0:
        return "non-positive volume (inward orientation)"
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.min() <= 1e-4 * area.mean():
        return f"degenerate face (area {area.min():.3g} m^2 vs mean {area.mean():.3g} m^2)"
    return None


def min_angle_deg(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(M,) float64 smallest interior angle of each triangle, degrees."""
    tri = V[F]
    ang = []
    for i in range(3):
        u = tri[:, (i + 1) % 3] - tri[:, i]
        w = tri[:, (i + 2) % 3] - tri[:, i]
        cos = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        ang.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.min(ang, axis=0)
