"""Embedded-deformation graph (Sumner, Schmid and Pauly 2007) over a template surface.

Nodes are vertices chosen by farthest-point sampling (uniform over the surface: each new node is the
vertex farthest from all nodes so far, distances measured along mesh edges by Dijkstra so that
nodes on touching parts, e.g. two legs, stay apart). Each vertex is bound to its ``k`` nearest nodes
(k = 4 by default) with the embedded-deformation weights

    w_j(v) = (1 - |v - g_j| / d_max)^2,   normalised to sum to 1,

where ``d_max`` is the distance to the (k+1)-th nearest node. Two nodes are neighbours when some
vertex is bound to both (Sumner's rule), which keeps the graph connected along the surface.

The graph type and its ``graph.npz`` file are :class:`hmdo_geom.deform.graph.DeformationGraph` (the
deformation stage reads them without importing this package); they are re-exported here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from hmdo_geom.deform.graph import GRAPH_SCHEMA_VERSION, DeformationGraph
from hmdo_geom.mesh.trimesh import TriMesh

log = logging.getLogger(__name__)

__all__ = ["GRAPH_SCHEMA_VERSION", "DeformationGraph", "GraphOptions", "build_deformation_graph",
           "farthest_point_nodes"]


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
