"""Topology report of a triangle mesh: holes, non-manifold elements, components, genus, volume.

Everything is vectorised over faces and half-edges (numpy + scipy.sparse.csgraph); no Python loop
runs over faces. Definitions (chosen to agree with MeshLab/pymeshlab where it reports the same thing):

- *edge*: an unordered vertex pair used by at least one face side; sides whose two ends are the
  same vertex (faces with a repeated index) are not edges.
- *boundary edge*: used by exactly one face; *non-manifold edge*: used by more than two.
- *boundary loop*: a chain of boundary edges that, at each vertex, goes on within the face fan it
  arrived in (the border walk MeshLab's ``number_holes`` does on manifold meshes). At a bow-tie vertex
  each fan keeps its own loop; two square holes touching at a corner make one figure-eight walk.
- *fan* of a vertex: its incident faces connected through shared edges that contain the vertex;
  a vertex with more than one fan (a bow-tie) is a non-manifold vertex.
- *connected component*: faces connected through shared edges, non-manifold edges included, which is
  pymeshlab's ``connected_components_number``; ``n_manifold_patches`` splits them at non-manifold
  edges as well. Faces touching only at a vertex are separate components (that vertex is non-manifold).
- *degenerate face*: a repeated vertex index, or an area below ``1e-12`` times the squared longest side
  (collinear corners at any scale).
- *genus*: from ``chi = V - E + F = 2C - 2g - b`` over referenced vertices; ``None`` for a non-manifold
  mesh and for a non-orientable one (odd ``2C - chi - b``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from hmdo_geom.mesh.trimesh import TriMesh

_DEGENERATE_REL_AREA = 1e-12


@dataclass(kw_only=True)
class TopologyReport:
    """Counts and flags describing a mesh's topology.

    Attributes
    ----------
    n_vertices, n_faces : int
        Sizes of the vertex and face arrays.
    n_referenced_vertices, n_unreferenced_vertices : int
        Vertices used / not used by any face (unreferenced ones are kept by the I/O, never dropped).
    n_duplicate_faces : int
        Faces whose vertex set repeats an earlier face (extra copies only).
    n_degenerate_faces : int
        Faces with a repeated index or (numerically) zero area.
    n_components : int
        Faces connected through shared edges (pymeshlab's ``connected_components_number``).
    n_manifold_patches : int
        Faces connected through edges with at most two faces (components cut at non-manifold edges).
    n_edges, n_boundary_edges, n_boundary_loops, n_nonmanifold_edges, n_nonmanifold_vertices : int
        See the module docstring.
    is_edge_manifold, is_vertex_manifold : bool
        No non-manifold edge / vertex.
    is_watertight : bool
        Faces present, no boundary edge, edge-manifold, no duplicate or degenerate face.
    is_oriented : bool
        Every interior edge (two faces) is traversed once in each direction.
    euler_characteristic : int
        ``n_referenced_vertices - n_edges + n_faces``.
    genus : int or None
        Total genus over all components; ``None`` when non-manifold or non-orientable.
    volume : float, cubic metres
        Signed divergence-theorem volume (positive for outward, counter-clockwise faces); meaningful
        only when watertight.
    bbox_min, bbox_max : tuple of 3 float, metres, or None
        Corners of the referenced vertices (all vertices when there are no faces; None when empty).
    bbox_diagonal : float, metres
        ``|bbox_max - bbox_min|`` (0.0 when empty).
    """

    n_vertices: int
    n_faces: int
    n_referenced_vertices: int
    n_unreferenced_vertices: int
    n_duplicate_faces: int
    n_degenerate_faces: int
    n_components: int
    n_manifold_patches: int
    n_edges: int
    n_boundary_edges: int
    n_boundary_loops: int
    n_nonmanifold_edges: int
    n_nonmanifold_vertices: int
    is_edge_manifold: bool
    is_vertex_manifold: bool
    is_watertight: bool
    is_oriented: bool
    euler_characteristic: int
    genus: int | None
    volume: float
    bbox_min: tuple[float, float, float] | None
    bbox_max: tuple[float, float, float] | None
    bbox_diagonal: float

    def to_dict(self) -> dict:
        """The report as plain Python types (ints, floats, bools, lists, None), ready for JSON."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def problems(self) -> list[str]:
        """Human-readable reasons the mesh is not a clean watertight genus-0 surface ([] when it is).

        Besides topology this lists unreferenced vertices (a template must not carry any) and a
        negative volume on a closed oriented mesh (faces wound inward).
        """
        out = []
        if self.n_faces == 0:
            return ["no faces"]
        if self.n_unreferenced_vertices:
            out.append(f"{self.n_unreferenced_vertices} unreferenced vertices (used by no face)")
        if self.n_duplicate_faces:
            out.append(f"{self.n_duplicate_faces} duplicate faces (same vertex set)")
        if self.n_degenerate_faces:
            out.append(f"{self.n_degenerate_faces} degenerate faces (repeated index or zero area)")
        if self.n_nonmanifold_edges:
            out.append(f"{self.n_nonmanifold_edges} non-manifold edges (used by more than two faces)")
        if self.n_nonmanifold_vertices:
            out.append(f"{self.n_nonmanifold_vertices} non-manifold vertices (more than one face fan)")
        if self.n_boundary_edges:
            out.append(f"{self.n_boundary_loops} boundary loops (holes) with {self.n_boundary_edges} "
                       "boundary edges (expected a closed surface)")
        if not self.is_oriented:
            out.append("faces are not consistently oriented (an interior edge is traversed twice "
                       "in the same direction)")
        if self.n_components != 1:
            out.append(f"{self.n_components} connected components (expected 1)")
        if self.genus is not None and self.genus != 0:
            out.append(f"genus {self.genus} (expected 0)")
        if self.is_edge_manifold and self.is_vertex_manifold and self.genus is None:
            out.append("non-orientable surface (no integer genus)")
        if self.is_watertight and self.is_oriented and self.volume < 0:
            out.append(f"negative volume {self.volume:.3g} m^3 (faces wound inward, expected "
                       "counter-clockwise seen from outside)")
        return out


def is_closed_genus0(report: TopologyReport) -> bool:
    """True when ``report`` describes a clean watertight, oriented, genus-0, single-piece surface."""
    return not report.problems()


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) component label of each node of the undirected graph with edges ``a[i] - b[i]``."""
    g = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
    return connected_components(g, directed=False)[1]


def topology_report(mesh: TriMesh) -> TopologyReport:
    """Measure the topology of ``mesh`` (see the module docstring for the definitions).

    Parameters
    ----------
    mesh : TriMesh
        ``vertices`` (N, 3) float64 metres, ``faces`` (F, 3) int64. Not modified.

    Returns
    -------
    TopologyReport
    """
    v, f = mesh.vertices, mesh.faces
    n, nf = len(v), len(f)
    referenced = np.zeros(n, dtype=bool)
    referenced[f.reshape(-1)] = True
    n_ref = int(referenced.sum())
    tri = v[f]
    n_dup, n_degenerate = _bad_faces(f, tri, n)
    he = _half_edges(f, n)
    count = he.count
    n_edges = len(count)
    forward = np.bincount(he.inv, weights=(he.he_from < he.he_to)[he.valid], minlength=n_edges)
    is_oriented = bool(np.all(forward[count == 2] == 1))
    n_boundary_edges = int((count == 1).sum())
    n_nonmanifold_edges = int((count > 2).sum())
    # Consecutive half-edges of one undirected edge (after sorting) are the links between faces.
    same = ~he.new[1:]
    ha, hb = he.hv[he.order[:-1][same]], he.hv[he.order[1:][same]]
    edge_ab = he.inv[he.order[:-1][same]]
    face_a, face_b = ha // 3, hb // 3
    n_components = int(len(np.unique(_components(nf, face_a, face_b)))) if nf else 0
    ok = count[edge_ab] <= 2
    n_patches = int(len(np.unique(_components(nf, face_a[ok], face_b[ok])))) if nf else 0
    fan, n_nonmanifold_vertices = _vertex_fans(f, n, he, ha, hb)
    n_loops = _boundary_loops(he, fan)

    is_edge_manifold = n_nonmanifold_edges == 0
    is_vertex_manifold = n_nonmanifold_vertices == 0
    chi = n_ref - n_edges + nf
    genus = None
    twice_g = 2 * n_components - chi - n_loops
    if nf and is_edge_manifold and is_vertex_manifold and twice_g % 2 == 0:
        genus = twice_g // 2
    volume, bbox_min, bbox_max, diag = _volume_and_box(v[referenced] if nf else v, tri)
    return TopologyReport(
        n_vertices=n, n_faces=nf, n_referenced_vertices=n_ref, n_unreferenced_vertices=n - n_ref,
        n_duplicate_faces=int(n_dup), n_degenerate_faces=n_degenerate, n_components=n_components,
        n_manifold_patches=n_patches, n_edges=n_edges, n_boundary_edges=n_boundary_edges,
        n_boundary_loops=n_loops, n_nonmanifold_edges=n_nonmanifold_edges,
        n_nonmanifold_vertices=n_nonmanifold_vertices, is_edge_manifold=is_edge_manifold,
        is_vertex_manifold=is_vertex_manifold,
        is_watertight=bool(nf and n_boundary_edges == 0 and is_edge_manifold and n_dup == 0
                           and n_degenerate == 0),
        is_oriented=is_oriented, euler_characteristic=int(chi), genus=genus, volume=volume,
        bbox_min=bbox_min, bbox_max=bbox_max, bbox_diagonal=diag,
    )


def _bad_faces(f: np.ndarray, tri: np.ndarray, n: int) -> tuple[int, int]:
    """(duplicate faces: same vertex set, degenerate faces: a repeated index or zero area).

    ``f`` (F, 3) int64 faces over ``n`` vertices, ``tri`` (F, 3, 3) float64 their corners, metres.
    """
    nf = len(f)
    sf = np.sort(f, axis=1)
    if n < 2 ** 20:  # pack each sorted triple into one int64 key (a 1-D unique is much faster)
        n_dup = nf - len(np.unique((sf[:, 0] * n + sf[:, 1]) * n + sf[:, 2]))
    else:
        n_dup = nf - len(np.unique(sf, axis=0))
    sides = tri[:, [1, 2, 0]] - tri
    cross = np.cross(sides[:, 0], -sides[:, 2])
    longest2 = (sides ** 2).sum(axis=2).max(axis=1) if nf else np.zeros(0)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    zero_area = np.linalg.norm(cross, axis=1) <= _DEGENERATE_REL_AREA * longest2
    return n_dup, int((repeated | zero_area).sum())


@dataclass(frozen=True, kw_only=True, eq=False)
class _HalfEdges:
    """The half-edges of a face list, grouped by undirected edge.

    Half-edge ``h = 3 * face + k`` runs from corner ``h`` to corner ``3 * face + (k + 1) % 3``.

    Attributes
    ----------
    flat : (3F,) int64, the vertex of each corner
    corner_from, corner_to : (3F,) int64, each half-edge's start and end corner
    he_from, he_to : (3F,) int64, their vertices
    valid : (3F,) bool, the half-edge joins two different vertices
    hv : (H,) int64, the valid half-edges
    order : (H,) int64, valid half-edges (indices into ``hv``) sorted by undirected edge, stable
    new : (H,) bool, the sorted half-edge starts a new undirected edge
    inv : (H,) int64, the undirected edge of each valid half-edge
    count : (E,) int64, half-edges per undirected edge
    """

    flat: np.ndarray
    corner_from: np.ndarray
    corner_to: np.ndarray
    he_from: np.ndarray
    he_to: np.ndarray
    valid: np.ndarray
    hv: np.ndarray
    order: np.ndarray
    new: np.ndarray
    inv: np.ndarray
    count: np.ndarray


def _half_edges(f: np.ndarray, n: int) -> _HalfEdges:
    """The half-edges of faces ``f`` (F, 3) int64 over ``n`` vertices, grouped by undirected edge."""
    nf = len(f)
    flat = f.reshape(-1)
    corner_from = np.arange(3 * nf)
    corner_to = (corner_from // 3) * 3 + (corner_from + 1) % 3
    he_from, he_to = flat, flat[corner_to]
    valid = he_from != he_to
    lo, hi = np.minimum(he_from, he_to), np.maximum(he_from, he_to)
    key = lo[valid] * np.int64(n) + hi[valid]
    order = np.argsort(key, kind="stable")  # half-edges grouped by undirected edge
    ks = key[order]
    new = np.concatenate([[True], ks[1:] != ks[:-1]]) if len(ks) else np.zeros(0, dtype=bool)
    edge_sorted = np.cumsum(new) - 1
    inv = np.empty_like(edge_sorted)
    inv[order] = edge_sorted  # undirected edge id of each valid half-edge
    return _HalfEdges(flat=flat, corner_from=corner_from, corner_to=corner_to, he_from=he_from, he_to=he_to,
                      valid=valid, hv=np.flatnonzero(valid), order=order, new=new, inv=inv,
                      count=np.bincount(edge_sorted))


def _vertex_fans(f: np.ndarray, n: int, he: _HalfEdges, ha: np.ndarray, hb: np.ndarray) -> tuple[np.ndarray, int]:
    """The fan of each corner (3F,) and the number of vertices with more than one fan (non-manifold).

    Corners of one vertex are linked through each shared edge (the half-edge pairs ``ha``, ``hb``) and
    within a face with a repeated index.
    """
    nf = len(f)
    corner_from, corner_to = he.corner_from, he.corner_to
    lo_corner = np.where(he.he_from < he.he_to, corner_from, corner_to)
    hi_corner = np.where(he.he_from < he.he_to, corner_to, corner_from)
    k = np.arange(3)
    rep_a = (np.arange(nf)[:, None] * 3 + k)[f == f[:, [1, 2, 0]]]
    rep_b = (rep_a // 3) * 3 + (rep_a + 1) % 3
    fan = _components(3 * nf, np.concatenate([lo_corner[ha], hi_corner[ha], rep_a]),
                      np.concatenate([lo_corner[hb], hi_corner[hb], rep_b]))
    fan_vertex = np.zeros(3 * nf, dtype=np.int64)
    fan_vertex[fan] = he.flat
    used_fans = np.unique(fan)
    n_fans = np.bincount(fan_vertex[used_fans], minlength=n)
    return fan, int((n_fans > 1).sum())


def _boundary_loops(he: _HalfEdges, fan: np.ndarray) -> int:
    """The number of boundary loops: chains of boundary half-edges between vertex fans."""
    bnd = he.hv[he.count[he.inv] == 1]
    if not len(bnd):
        return 0
    a, b = fan[he.corner_from[bnd]], fan[he.corner_to[bnd]]
    nodes, ab = np.unique(np.concatenate([a, b]), return_inverse=True)
    ab = ab.reshape(-1)
    labels = _components(len(nodes), ab[: len(bnd)], ab[len(bnd):])
    return int(len(np.unique(labels)))


def _volume_and_box(pts: np.ndarray, tri: np.ndarray) -> tuple[float, tuple | None, tuple | None, float]:
    """(signed volume m³ of the faces ``tri`` (F, 3, 3), bbox min, bbox max, bbox diagonal m) of ``pts`` (K, 3).

    No points: (0.0, None, None, 0.0).
    """
    if not len(pts):
        return 0.0, None, None, 0.0
    bmin, bmax = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (bmin + bmax)  # origin for the volume sum: translation-invariant, less round-off
    t0 = tri - centre
    volume = float(np.einsum("ij,ij->", t0[:, 0], np.cross(t0[:, 1], t0[:, 2])) / 6.0)
    return volume, tuple(map(float, bmin)), tuple(map(float, bmax)), float(np.linalg.norm(bmax - bmin))
