"""Heat-method geodesics (Crane et al. 2013) over a template, one source at a time, memoised (Eq. 11).

:class:`~hmdo_geom.deform.contact.ContactDiffuser` precomputes the template's per-face areas, corner
cotangents and hat-function gradients once (:func:`face_terms`, held in :class:`TemplateGeometry`);
a :class:`PatchSystem` assembles the cotangent stiffness and lumped mass of the faces of a vertex set
(the whole template by default; Neumann boundaries on a patch), factorises the two heat-method systems
(``M + t K`` with ``t = h²`` and ``K``) with Eigen's sparse Cholesky (:class:`SPDSolver`, through
``igl.min_quad_with_fixed``) and solves one source at a time (:meth:`PatchSystem.distances`: two
back-substitutions and two sparse products, ~2 ms on a 10k-vertex template).

The contacts of a frame lie on the **template** (rest) surface, so a source's distance field does not
depend on the frame: :class:`GeodesicMemo` keeps each source's field, truncated at a radius (the
largest reach any contact can use), for every later iteration and frame, least recently used first out
past a byte budget. A column is always solved alone, by the same operations, and the truncation only
leaves out entries beyond the radius asked for, so a memoised field equals a fresh one bit for bit and
what the memo holds (the history of earlier frames, evictions) never changes a result: a resumed run
gives the same outputs as an uninterrupted one. Units: metres.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import igl
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

__all__ = ["TemplateGeometry", "face_terms", "SPDSolver", "PatchSystem", "GeodesicMemo"]


@dataclass(frozen=True, kw_only=True, eq=False)
class TemplateGeometry:
    """A template's vertices and the per-face terms of :func:`face_terms`.

    Attributes
    ----------
    V : (N, 3) float64, metres
    F : (F, 3) int64
    area : (F,) float64, m²
    cot : (F, 3) float64, corner cotangents
    grad : (F, 3, 3) float64, hat-function gradients per corner, 1/m
    heat_time : float, m², the heat method's time step (libigl's default h²)
    mean_edge : float, metres, the mean edge length h
    """

    V: np.ndarray
    F: np.ndarray
    area: np.ndarray
    cot: np.ndarray
    grad: np.ndarray
    heat_time: float
    mean_edge: float


def face_terms(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-face area (F,), corner cotangents (F, 3) and hat-function gradients (F, 3 corners, 3 xyz)."""
    x = V[F]  # (F, 3, 3)
    e = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], axis=1)  # edge opposite corner k
    cross = np.cross(e[:, 0], e[:, 1])
    dbl = np.linalg.norm(cross, axis=1)
    safe = np.where(dbl > 0, dbl, 1.0)
    normal = cross / safe[:, None]
    # cot of the angle at corner k: between the two edges leaving it, = −e_{k+1}·e_{k+2} / |e_{k+1} × e_{k+2}|
    cot = np.stack([-(e[:, 1] * e[:, 2]).sum(1), -(e[:, 2] * e[:, 0]).sum(1), -(e[:, 0] * e[:, 1]).sum(1)],
                   axis=1) / safe[:, None]
    grad = np.cross(normal[:, None, :], e) / safe[:, None, None]  # ∇φ_k = N × e_k / (2A)
    return 0.5 * dbl, cot, grad


class SPDSolver:
    """A sparse symmetric positive-definite factorisation with multi-column solves (libigl's Eigen LLT).

    SciPy's SuperLU solves many right-hand sides column by column through its own reference kernels,
    ~15× slower here than Eigen's simplicial Cholesky behind ``igl.min_quad_with_fixed``.
    """

    def __init__(self, A: sp.spmatrix) -> None:
        self._n = A.shape[0]
        self._data = igl.min_quad_with_fixed_data()
        igl.min_quad_with_fixed_precompute(sp.csc_matrix(A), np.zeros(0, dtype=np.int64),
                                           sp.csc_matrix((0, self._n)), True, self._data)

    def solve(self, B: np.ndarray) -> np.ndarray:
        """(n, k) solution of ``A Z = B``."""
        k = B.shape[1]
        # min ½ Zᵀ A Z + Zᵀ C  gives  A Z = −C
        return igl.min_quad_with_fixed_solve(self._data, np.ascontiguousarray(-B), np.zeros((0, k)),
                                             np.zeros((0, k)))


class PatchSystem:
    """The two heat-method systems of a template (or of one patch of it), factorised.

    Built from the template's per-face terms (:class:`TemplateGeometry`) for the faces whose corners all lie in
    ``patch`` (Neumann boundaries; the whole template by default); :meth:`distances` solves one source.

    Parameters
    ----------
    geometry : TemplateGeometry
    patch : (P,) int64, sorted template vertex ids, optional (default: every vertex)
    """

    def __init__(self, geometry: TemplateGeometry, patch: np.ndarray | None = None) -> None:
        n = len(geometry.V)
        self.patch = np.arange(n, dtype=np.int64) if patch is None else np.asarray(patch, dtype=np.int64)
        self.in_patch = np.zeros(n, dtype=bool)
        self.in_patch[self.patch] = True
        fsel = np.flatnonzero(self.in_patch[geometry.F].all(axis=1))
        self.local = np.full(n, -1, dtype=np.int64)
        self.local[self.patch] = np.arange(len(self.patch))
        Fl = self.local[geometry.F[fsel]]
        P, Fn = len(self.patch), len(fsel)
        self.Fl, self.Fn = Fl, Fn
        if Fn == 0:
            return
        # cotangent stiffness K = −L (positive semi-definite) and lumped (barycentric) mass, from the
        # per-face terms precomputed on the template; only the patch's faces, i.e. Neumann boundaries
        w = 0.5 * geometry.cot[fsel]  # weight of the edge opposite each corner
        rows = np.concatenate([Fl[:, 1], Fl[:, 2], Fl[:, 2], Fl[:, 0], Fl[:, 0], Fl[:, 1]])
        cols = np.concatenate([Fl[:, 2], Fl[:, 1], Fl[:, 0], Fl[:, 2], Fl[:, 1], Fl[:, 0]])
        vals = -np.concatenate([w[:, 0], w[:, 0], w[:, 1], w[:, 1], w[:, 2], w[:, 2]])
        K = sp.csr_matrix((vals, (rows, cols)), shape=(P, P))
        K = K - sp.diags(np.asarray(K.sum(axis=1)).ravel())
        area = geometry.area[fsel]
        mass = np.bincount(Fl.ravel(), weights=np.repeat(area / 3.0, 3), minlength=P)
        lonely = mass <= 0  # a patch vertex without patch faces: a unit row keeps the systems regular
        mass_reg = np.where(lonely, 1.0, mass)
        Vp = geometry.V[self.patch]
        extent = float(np.linalg.norm(Vp.max(axis=0) - Vp.min(axis=0))) or geometry.mean_edge
        eps = 1e-4 / extent**2  # far below the patch's first Neumann eigenvalue (~10 / extent²)
        self.heat = SPDSolver(sp.diags(mass_reg) + geometry.heat_time * K)
        self.poisson = SPDSolver(K + sp.diags(eps * mass + lonely))
        _, self.comp = connected_components(K, directed=False)
        # face gradient g = G u, (3 Fn,) rows (face, xyz); weak divergence Gᵀ A X scattered to the vertices
        grad = geometry.grad[fsel]  # (Fn, 3 corners, 3 xyz) gradients of the hat functions
        g_rows = np.repeat(np.arange(3 * Fn), 3)
        g_cols = np.repeat(Fl[:, None, :], 3, axis=1).ravel()  # (f, d, k) -> vertex of corner k
        g_vals = grad.transpose(0, 2, 1).ravel()
        self._G = sp.csr_matrix((g_vals, (g_rows, g_cols)), shape=(3 * Fn, P))
        self._D = sp.csr_matrix((g_vals * np.repeat(area, 9), (g_cols, g_rows)), shape=(P, 3 * Fn))

    def covers(self, vertex_ids: np.ndarray) -> bool:
        """Whether every vertex of ``vertex_ids`` lies in the patch."""
        return bool(self.in_patch[vertex_ids].all())

    def distances(self, vertex: int) -> np.ndarray:
        """(P,) float64 metres: heat-method distances from template vertex ``vertex`` over the patch's rows
        (``inf`` in other connected components). One source alone, always by the same operations, so the
        result does not depend on what was solved before."""
        P = len(self.patch)
        lv = int(self.local[int(vertex)])
        if lv < 0:
            raise ValueError(f"vertex: {vertex} is not in the patch of {P} vertices")
        if self.Fn == 0:
            out = np.full(P, np.inf)
            out[lv] = 0.0
            return out
        b = np.zeros((P, 1))
        b[lv, 0] = 1.0
        u = self.heat.solve(b)[:, 0]
        g = (self._G @ u).reshape(self.Fn, 3)
        norm = np.sqrt((g * g).sum(axis=1))
        X = g / -np.where(norm > 0, norm, 1.0)[:, None]
        # least squares ∇φ ≈ X: K φ = Gᵀ A X (weak divergence)
        phi = self.poisson.solve((self._D @ X.ravel())[:, None])[:, 0]
        phi -= phi[lv]
        np.maximum(phi, 0.0, out=phi)
        return np.where(self.comp == self.comp[lv], phi, np.inf)


class GeodesicMemo:
    """Single-source distance fields of one :class:`PatchSystem`, truncated and memoised (LRU by bytes).

    Parameters
    ----------
    system : PatchSystem
        Usually over the whole template (its fields then depend on nothing but the template).
    radius : float, metres
        Each field is kept up to at least this distance (a request for more solves it again and keeps it
        up to that).
    max_bytes : int
        Budget of the kept fields (12 bytes per kept vertex); the least recently used go first.
    """

    def __init__(self, system: PatchSystem, *, radius: float, max_bytes: int) -> None:
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius: expected a positive distance in metres, got {radius}")
        self.system = system
        self.radius = float(radius)
        self.max_bytes = int(max_bytes)
        self._fields: OrderedDict[int, tuple[float, np.ndarray, np.ndarray]] = OrderedDict()
        self.n_bytes = 0
        self.n_solved = 0  # fields solved (misses), for diagnostics

    def __len__(self) -> int:
        return len(self._fields)

    def field(self, vertex: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Rows (K,) int32 template ids and distances (K,) float64 metres of every vertex of ``vertex``'s field
        within at least ``radius`` (entries up to the kept radius, ascending row order)."""
        v = int(vertex)
        hit = self._fields.get(v)
        if hit is not None and hit[0] >= radius:
            self._fields.move_to_end(v)
            return hit[1], hit[2]
        keep_r = max(self.radius, 1.25 * float(radius))
        D = self.system.distances(v)
        sel = np.flatnonzero(D <= keep_r)
        rows = self.system.patch[sel].astype(np.int32)
        dist = D[sel]
        self.n_solved += 1
        if hit is not None:
            self.n_bytes -= hit[1].nbytes + hit[2].nbytes
        self._fields[v] = (keep_r, rows, dist)
        self._fields.move_to_end(v)
        self.n_bytes += rows.nbytes + dist.nbytes
        while self.n_bytes > self.max_bytes and len(self._fields) > 1:
            _, (_, r, d) = self._fields.popitem(last=False)
            self.n_bytes -= r.nbytes + d.nbytes
        return rows, dist

    def columns(self, sources: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fields of ``sources`` (S,) each within at least ``radius`` (S,) metres, concatenated in source order.

        Returns
        -------
        rows : (K,) int64 template ids, distance : (K,) float64 metres, column : (K,) int64 position in ``sources``
        """
        src = np.asarray(sources, dtype=np.int64).ravel()
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), src.shape)
        parts = [self.field(int(v), float(rv)) for v, rv in zip(src.tolist(), r.tolist(), strict=True)]
        if not parts:
            return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=np.int64)
        rows = np.concatenate([p[0] for p in parts]).astype(np.int64)
        dist = np.concatenate([p[1] for p in parts])
        col = np.repeat(np.arange(len(src)), [len(p[0]) for p in parts])
        return rows, dist, col
