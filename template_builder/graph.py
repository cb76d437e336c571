"""Embedded-deformation graph (Sumner, Schmid and Pauly 2007) over a template surface.

Nodes are vertices chosen by farthest-point sampling (uniform over the surface: each new node is the
vertex farthest from all nodes so far, distances measured along mesh edges by Dijkstra so that
nodes on touching parts, e.g. two legs, stay apart). Each vertex is bound to its ``k`` nearest nodes
(k = 4 by default) with the embedded-deformation weights

    w_j(v) = (1 - |v - g_j| / d_max)^2,   normalised to sum to 1,

where ``d_max`` is the distance to the (k+1)-th nearest node. Two nodes are neighbours when some
vertex is bound to both (Sumner's rule), which keeps the graph connected along the surface.

``graph.npz`` arrays (all written by :meth:`DeformationGraph.to_npz_dict`):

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

GRAPH_SCHEMA_VERSION = 1


@dataclass(kw_only=True)
class GraphOptions:
    """Settings of :func:`build_deformation_graph`.

    Attributes
    ----------
    n_nodes : int
        Number of graph nodes (600 for a 10k-vertex template: about 11 mm apart on a doll; with 300 (16 mm)
        the graph itself cannot follow a finger's dent, benchmarks/deformation.py).
    k : int
        Nodes bound to each vertex.
    seed : int
        Picks the first node (the rest follow deterministically).
    """

    n_nodes: int = 600
    k: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"GraphOptions.k: got {self.k}, expected >= 1")
        if self.n_nodes < self.k + 1:
            raise ValueError(f"GraphOptions.n_nodes: got {self.n_nodes}, expected > k = {self.k}")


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


def _edge_graph(mesh: TriMesh):
    from scipy.sparse import coo_matrix

    e = mesh.edges_unique()
    w = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
    n = len(mesh.vertices)
    return coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                                np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n)).tocsr()


def farthest_point_nodes(mesh: TriMesh, n_nodes: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Farthest-point sampling of vertices by edge-path (Dijkstra) distance.

    Returns
    -------
    node_vertex : (M,) int64
        Chosen vertex indices (M = min(n_nodes, referenced vertices)).
    dist : (N,) float64, metres
        Final distance of every vertex to its nearest node.
    """
    from scipy.sparse.csgraph import dijkstra

    g = _edge_graph(mesh)
    used = np.unique(mesh.faces.reshape(-1))
    rng = np.random.default_rng(seed)
    first = int(used[rng.integers(len(used))])
    dist = np.full(len(mesh.vertices), np.inf)
    dist[np.setdiff1d(np.arange(len(mesh.vertices)), used)] = -np.inf  # never pick unreferenced vertices
    chosen = []
    nxt = first
    for _ in range(min(n_nodes, len(used))):
        chosen.append(nxt)
        limit = float(dist[dist < np.inf].max()) if np.isfinite(dist).any() and len(chosen) > 1 else np.inf
        d = dijkstra(g, indices=nxt, limit=limit)
        dist = np.minimum(dist, d)
        nxt = int(np.argmax(dist))
    return np.asarray(chosen, dtype=np.int64), dist


def build_deformation_graph(mesh: TriMesh, options: GraphOptions | None = None) -> DeformationGraph:
    """Deformation graph of ``mesh`` (see the module docstring).

    Parameters
    ----------
    mesh : TriMesh
        The template, metres; not modified.
    options : GraphOptions, optional
    """
    from scipy.spatial import cKDTree

    opts = options or GraphOptions()
    if len(mesh.faces) == 0:
        raise ValueError("build_deformation_graph: mesh.faces: got 0 faces, expected a triangle mesh")
    node_vertex, _ = farthest_point_nodes(mesh, opts.n_nodes, seed=opts.seed)
    if len(node_vertex) < opts.k + 1:
        raise ValueError(f"build_deformation_graph: only {len(node_vertex)} nodes possible, expected > k = {opts.k}")
    nodes = mesh.vertices[node_vertex]
    tree = cKDTree(nodes)
    d, idx = tree.query(mesh.vertices, k=opts.k + 1)
    d_max = d[:, -1:]
    w = (1.0 - d[:, :-1] / np.maximum(d_max, 1e-12)) ** 2
    s = w.sum(axis=1, keepdims=True)
    w = np.where(s > 0, w / np.where(s > 0, s, 1.0), 1.0 / opts.k)
    vn = idx[:, :-1].astype(np.int64)
    # Neighbours: nodes sharing a vertex.
    pairs = np.concatenate([vn[:, [a, b]] for a in range(opts.k) for b in range(a + 1, opts.k)])
    pairs.sort(axis=1)
    pairs = np.unique(pairs[pairs[:, 0] != pairs[:, 1]], axis=0)
    dn, _ = tree.query(nodes, k=2)
    log.debug("deformation graph: %d nodes, %d edges", len(nodes), len(pairs))
    return DeformationGraph(nodes=nodes.copy(), node_vertex=node_vertex, vertex_nodes=vn, vertex_weights=w,
                            edges=pairs.astype(np.int64), node_radius=dn[:, 1].astype(np.float64))
