"""Heat-method geodesics (Crane et al. 2013) over a patch of a template, for the contact diffusion (Eq. 11).

:class:`~hmdo_geom.deform.contact.ContactDiffuser` precomputes the template's per-face areas, corner
cotangents and hat-function gradients once (:func:`face_terms`, held in :class:`TemplateGeometry`);
a :class:`PatchSystem` assembles the cotangent stiffness and lumped mass of the faces of one patch
(Neumann boundaries), factorises the two heat-method systems (``M + t K`` with ``t = h²`` and ``K``)
with Eigen's sparse Cholesky (:class:`SPDSolver`, through ``igl.min_quad_with_fixed``) and solves
sources in column batches, keeping each source's distances for later calls. Units: metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

__all__ = ["TemplateGeometry", "face_terms", "SPDSolver", "PatchSystem"]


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
    """The two heat-method systems of one template patch, factorised, with the columns solved so far.

    Built from the template's per-face terms (:class:`TemplateGeometry`) for the faces whose corners all lie in
    ``patch`` (Neumann boundaries); :meth:`columns` solves sources in batches and keeps each source's
    distances, so a later call with the same sources (the next solver iteration) costs nothing.

    Parameters
    ----------
    geometry : TemplateGeometry
    patch : (P,) int64, sorted template vertex ids
    """

    def __init__(self, geometry: TemplateGeometry, patch: np.ndarray) -> None:
        n = len(geometry.V)
        self.patch = np.asarray(patch, dtype=np.int64)
        self.in_patch = np.zeros(n, dtype=bool)
        self.in_patch[self.patch] = True
        fsel = np.flatnonzero(self.in_patch[geometry.F].all(axis=1))
        self.local = np.full(n, -1, dtype=np.int64)
        self.local[self.patch] = np.arange(len(self.patch))
        Fl = self.local[geometry.F[fsel]]
        P, Fn = len(self.patch), len(fsel)
        self._known: dict[int, np.ndarray] = {}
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
        self.grad = geometry.grad[fsel]  # (Fn, 3 corners, 3 xyz) gradients of the hat functions
        self.agrad = self.grad * area[:, None, None]
        self.scatter = sp.csr_matrix((np.ones(3 * Fn), (Fl.ravel(), np.arange(3 * Fn))), shape=(P, 3 * Fn))

    def covers(self, vertex_ids: np.ndarray) -> bool:
        """Whether every vertex of ``vertex_ids`` lies in the patch."""
        return bool(self.in_patch[vertex_ids].all())

    def _solve(self, src_l: np.ndarray) -> np.ndarray:
        """(P, s) distances from the local source rows ``src_l``, metres (inf in other components)."""
        P, Fl, grad = len(self.patch), self.Fl, self.grad
        s = len(src_l)
        if self.Fn == 0:
            out = np.full((P, s), np.inf)
            out[src_l, np.arange(s)] = 0.0
            return out
        B = np.zeros((P, s))
        B[src_l, np.arange(s)] = 1.0
        u = self.heat.solve(B)
        g = np.einsum("fkd,fks->fds", grad, u[Fl])  # (Fn, 3, s) face gradients of u
        norm = np.sqrt(np.einsum("fds,fds->fs", g, g))
        X = g / -np.where(norm > 0, norm, 1.0)[:, None, :]
        # least squares ∇φ ≈ X: K φ = Gᵀ A X (weak divergence), scattered from face corners
        corner = np.einsum("fkd,fds->fks", self.agrad, X).reshape(3 * self.Fn, s)
        phi = self.poisson.solve(self.scatter @ corner)
        phi -= phi[src_l, np.arange(s)][None, :]
        np.maximum(phi, 0.0, out=phi)
        same = self.comp[:, None] == self.comp[src_l][None, :]
        return np.where(same, phi, np.inf)

    def columns(self, src: np.ndarray, batch: int):
        """Yield ``(cols, distance)`` per batch of ``batch`` sources: positions in ``src`` and (P, s) metres."""
        new = np.array([v for v in dict.fromkeys(src.tolist()) if v not in self._known], dtype=np.int64)
        for lo in range(0, len(new), batch):
            c = new[lo:lo + batch]
            D = self._solve(self.local[c])
            for j, v in enumerate(c.tolist()):
                self._known[v] = D[:, j]
        for lo in range(0, len(src), batch):
            c = np.arange(lo, min(lo + batch, len(src)))
            yield c, np.stack([self._known[int(v)] for v in src[c]], axis=1)
