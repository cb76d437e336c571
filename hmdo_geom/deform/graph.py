"""Embedded-deformation model (paper Eq. 7; Sumner, Schmid and Pauly 2007) on a template's graph.

Each graph node ``g_s`` carries an affine map ``A_s`` (3×3) and a translation ``t_s``; a template
vertex ``v`` bound to the nodes ``S(v)`` (the ``k`` nearest, k = 4) with weights ``w(v, g_s)`` moves to

    ṽ = Σ_s w(v, g_s) [A_s (v − g_s) + g_s + t_s].                                     (Eq. 7)

The model works in the **object frame** (the template's own frame, before ``world_from_object``): the
deformed world vertices are ``R ṽ + t``. Working there makes the map linear in the parameters with a
constant Jacobian per template, ``ṽ = J x + b``, so ``J`` (3N × 12M, sparse, 16 non-zeros per row for
k = 4) is built once. Paper Eq. 7 writes the same map on the posed template ``v̂ = R v + t``; both give
the same surface because a rigid motion commutes with the blend (``A_world = R A Rᵀ``).

Parameters ``x`` are an (M, 12) float64 array, one row per node: ``A`` row-major (9 entries, the
first 9 columns) then ``t`` (3 entries, metres). :func:`identity_params` is the undeformed state.
Flattened, node ``s``'s entries are ``x.ravel()[12 s : 12 s + 12]``; vertex coordinates are flattened
``[x0, y0, z0, x1, …]``.

The graph itself (:class:`DeformationGraph`, built by :func:`template_builder.graph.build_deformation_graph`
and written as ``graph.npz``) is defined here, so the deformation stage reads it without importing
``template_builder``. ``graph.npz`` arrays (all written by :meth:`DeformationGraph.to_npz_dict`):

=====================  ==================  ==================================================
``nodes``              (M, 3) float64      node positions, metres (template frame)
``node_vertex``        (M,) int64          template vertex index of each node
``vertex_nodes``       (N, k) int64        the k nodes each vertex is bound to (nearest first)
``vertex_weights``     (N, k) float64      their weights, rows sum to 1
``edges``              (E, 2) int64        node neighbour pairs, i < j, unique
``node_radius``        (M,) float64        sampling radius: distance to the nearest other node, m
``k``                  () int64            nodes per vertex
``schema_version``     () int64            1
=====================  ==================  ==================================================
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from hmdo_geom.mesh.trimesh import TriMesh

log = logging.getLogger(__name__)

__all__ = ["GRAPH_SCHEMA_VERSION", "N_NODE_PARAMS", "DeformationGraph", "EmbeddedDeformation", "identity_params",
           "check_graph"]

N_NODE_PARAMS = 12
GRAPH_SCHEMA_VERSION = 1


@dataclass(kw_only=True)
class DeformationGraph:
    """A deformation graph bound to a template (see the module docstring for the arrays)."""

    nodes: np.ndarray
    node_vertex: np.ndarray
    vertex_nodes: np.ndarray
    vertex_weights: np.ndarray
    edges: np.ndarray
    node_radius: np.ndarray

    @property
    def k(self) -> int:
        return int(self.vertex_nodes.shape[1])

    def to_npz_dict(self) -> dict[str, np.ndarray]:
        return {"nodes": self.nodes, "node_vertex": self.node_vertex, "vertex_nodes": self.vertex_nodes,
                "vertex_weights": self.vertex_weights, "edges": self.edges, "node_radius": self.node_radius,
                "k": np.int64(self.k), "schema_version": np.int64(GRAPH_SCHEMA_VERSION)}

    @classmethod
    def from_npz(cls, path) -> DeformationGraph:
        """Read ``graph.npz``; raises ValueError naming a missing array."""
        with np.load(path) as z:
            need = ("nodes", "node_vertex", "vertex_nodes", "vertex_weights", "edges", "node_radius")
            miss = [n for n in need if n not in z]
            if miss:
                raise ValueError(f"{path}: missing arrays {miss} (expected {list(need)})")
            return cls(**{n: z[n] for n in need})

    def apply(self, rotations: np.ndarray, translations: np.ndarray, vertices: np.ndarray) -> np.ndarray:
        """Embedded deformation of ``vertices`` (N, 3): ``sum_j w_j [R_j (v - g_j) + g_j + t_j]``.

        Parameters
        ----------
        rotations : (M, 3, 3) float64
        translations : (M, 3) float64, metres
        vertices : (N, 3) float64, metres (the template vertices this graph was built on)
        """
        g = self.nodes[self.vertex_nodes]  # (N, k, 3)
        local = vertices[:, None, :] - g
        moved = np.einsum("nkij,nkj->nki", rotations[self.vertex_nodes], local) + g + translations[self.vertex_nodes]
        return np.einsum("nk,nki->ni", self.vertex_weights, moved)


def identity_params(n_nodes: int) -> np.ndarray:
    """(M, 12) float64 parameters of the undeformed state: ``A = I``, ``t = 0``."""
    x = np.zeros((int(n_nodes), N_NODE_PARAMS))
    x[:, [0, 4, 8]] = 1.0
    return x


def check_graph(template: TriMesh, graph, *, source: str = "graph") -> None:
    """Raise ValueError (one line) when ``graph`` does not belong to ``template``.

    Parameters
    ----------
    template : TriMesh, the template (object frame, metres)
    graph : DeformationGraph
    source : str, names the graph's file in the message
    """
    n = template.n_vertices
    vn, vw = np.asarray(graph.vertex_nodes), np.asarray(graph.vertex_weights)
    m = len(graph.nodes)
    if vn.ndim != 2 or vn.shape[0] != n:
        raise ValueError(f"{source}: vertex_nodes has shape {vn.shape}, expected ({n}, k) for a template "
                         f"of {n} vertices (template and graph topology differ; rebuild it with "
                         "`hmdo template graph --template DIR`)")
    if vw.shape != vn.shape:
        raise ValueError(f"{source}: vertex_weights has shape {vw.shape}, expected {vn.shape} like vertex_nodes")
    if vn.size and (vn.min() < 0 or vn.max() >= m):
        raise ValueError(f"{source}: vertex_nodes index nodes in [{vn.min()}, {vn.max()}], expected [0, {m})")
    nv = np.asarray(graph.node_vertex)
    if nv.shape != (m,) or (m and (nv.min() < 0 or nv.max() >= n)):
        raise ValueError(f"{source}: node_vertex has shape {nv.shape} or indices outside [0, {n}), "
                         f"expected ({m},) indices of template vertices")
    off = float(np.linalg.norm(template.vertices[nv] - graph.nodes, axis=1).max()) if m else 0.0
    if off > 1e-6:
        raise ValueError(f"{source}: nodes lie up to {off * 1e3:.2f} mm from their template vertices "
                         "(node_vertex), expected 0: the graph was built on another mesh")
    e = np.asarray(graph.edges)
    if e.ndim != 2 or e.shape[1] != 2 or (e.size and (e.min() < 0 or e.max() >= m)):
        raise ValueError(f"{source}: edges has shape {e.shape}, expected (E, 2) node indices in [0, {m})")


@dataclass(kw_only=True, eq=False)
class EmbeddedDeformation:
    """The ED map of one template with its constant sparse Jacobian (build once per template).

    Attributes
    ----------
    rest : (N, 3) float64, metres, template vertices (object frame)
    nodes : (M, 3) float64, metres, node positions ``g_s``
    vertex_nodes : (N, k) int64
    vertex_weights : (N, k) float64, rows sum to 1
    edges : (E, 2) int64, undirected node neighbour pairs (the regulariser uses both directions)
    jacobian : scipy.sparse.csr_matrix (3N, 12M), ``d ṽ / d x``
    offset : (3N,) float64, metres, ``b = Σ_s w g_s`` so that ``ṽ = J x + b``
    """

    rest: np.ndarray
    nodes: np.ndarray
    vertex_nodes: np.ndarray
    vertex_weights: np.ndarray
    edges: np.ndarray
    jacobian: object
    offset: np.ndarray

    @classmethod
    def from_graph(cls, template: TriMesh, graph, *, source: str = "graph") -> EmbeddedDeformation:
        """Bind ``graph`` (``template_builder.graph.DeformationGraph``) to ``template`` (checked)."""
        check_graph(template, graph, source=source)
        rest = np.asarray(template.vertices, dtype=np.float64)
        nodes = np.asarray(graph.nodes, dtype=np.float64)
        vn = np.asarray(graph.vertex_nodes, dtype=np.int64)
        vw = np.asarray(graph.vertex_weights, dtype=np.float64)
        jac, off = _build_jacobian(rest, nodes, vn, vw)
        return cls(rest=rest, nodes=nodes, vertex_nodes=vn, vertex_weights=vw,
                   edges=np.asarray(graph.edges, dtype=np.int64).reshape(-1, 2), jacobian=jac, offset=off)

    @property
    def n_nodes(self) -> int:
        return int(len(self.nodes))

    @property
    def n_vertices(self) -> int:
        return int(len(self.rest))

    @property
    def n_params(self) -> int:
        return N_NODE_PARAMS * self.n_nodes

    def identity(self) -> np.ndarray:
        """(M, 12) undeformed parameters."""
        return identity_params(self.n_nodes)

    def apply(self, params: np.ndarray) -> np.ndarray:
        """Deformed vertices (N, 3) float64, metres, object frame, for ``params`` (M, 12) (Eq. 7, vectorised)."""
        x = self._check(params)
        A = x[:, :9].reshape(-1, 3, 3)[self.vertex_nodes]  # (N, k, 3, 3)
        t = x[:, 9:][self.vertex_nodes]  # (N, k, 3)
        g = self.nodes[self.vertex_nodes]
        moved = np.einsum("nkij,nkj->nki", A, self.rest[:, None, :] - g) + g + t
        return np.einsum("nk,nki->ni", self.vertex_weights, moved)

    def apply_linear(self, params: np.ndarray) -> np.ndarray:
        """The same as :meth:`apply` through the sparse Jacobian: ``(J x + b).reshape(N, 3)``."""
        x = self._check(params)
        return (self.jacobian @ x.ravel() + self.offset).reshape(-1, 3)

    def node_predictions(self, params: np.ndarray) -> np.ndarray:
        """(E2, 3) metres: for each directed edge (m → n), ``g_m + t_m + A_m (g_n − g_m) − (g_n + t_n)``."""
        x = self._check(params)
        m, n = self.directed_edges().T
        A = x[:, :9].reshape(-1, 3, 3)
        t = x[:, 9:]
        d = self.nodes[n] - self.nodes[m]
        return np.einsum("eij,ej->ei", A[m], d) + self.nodes[m] + t[m] - self.nodes[n] - t[n]

    def directed_edges(self) -> np.ndarray:
        """(2E, 2) int64, both directions of every neighbour pair."""
        return np.concatenate([self.edges, self.edges[:, ::-1]])

    def _check(self, params: np.ndarray) -> np.ndarray:
        x = np.asarray(params, dtype=np.float64)
        if x.shape != (self.n_nodes, N_NODE_PARAMS):
            raise ValueError(f"params: expected shape ({self.n_nodes}, {N_NODE_PARAMS}), got {x.shape}")
        return x


def _build_jacobian(rest: np.ndarray, nodes: np.ndarray, vn: np.ndarray, vw: np.ndarray):
    """Sparse ``d ṽ / d x`` (3N, 12M) and offset ``b`` (3N,) of the linear ED map."""
    from scipy.sparse import csr_matrix

    n, k = vn.shape
    local = rest[:, None, :] - nodes[vn]  # (N, k, 3)
    rows, cols, vals = [], [], []
    for r in range(3):  # output coordinate r depends on A row r (3 entries) and t_r
        row = np.broadcast_to((3 * np.arange(n) + r)[:, None, None], (n, k, 4))
        col = 12 * vn[:, :, None] + np.array([3 * r, 3 * r + 1, 3 * r + 2, 9 + r])[None, None, :]
        val = np.concatenate([vw[:, :, None] * local, vw[:, :, None]], axis=2)
        rows.append(row.ravel())
        cols.append(col.ravel())
        vals.append(val.ravel())
    J = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(3 * n, 12 * len(nodes)))
    J.sum_duplicates()
    offset = np.einsum("nk,nki->ni", vw, nodes[vn]).ravel()
    return J, offset
