"""Bone-heat skinning weights (Baran & Popović 2007, "Automatic rigging and animation of 3D characters").

Each bone's weight is the equilibrium temperature of the surface when the bone is a heat source:
with ``L = M⁻¹ C`` (libigl's cotangent matrix ``C`` and Voronoi mass matrix ``M``) and ``H`` the
diagonal heat-transfer coefficients ``c / d_i²`` (``d_i`` the distance from vertex ``i`` to its nearest
bone), solve per bone ``b``

    (-L + H) w_b = H p_b,        p_b[i] = 1 where bone ``b`` is the nearest bone to vertex ``i``, else 0.

Multiplied by ``M`` the system is symmetric positive definite, ``(-C + M H) w_b = M H p_b``; one sparse
LU factorisation serves all bones. Because ``Σ_b p_b = 1`` and ``L 1 = 0`` the weights sum to one up
to round-off; small negative values (from obtuse triangles) are clipped and rows renormalised.
Visibility of the bone from the vertex (Baran's refinement) is not tested: the hand's bones lie
inside their own tube, so the nearest bone is visible.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import igl
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

logger = logging.getLogger(__name__)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances ``(N,)`` float64 (metres) from points ``p (N, 3)`` to the segment ``a``–``b`` ``(3,)``."""
    ab = b - a
    t = np.clip((p - a) @ ab / max(float(ab @ ab), 1e-30), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def bone_heat_weights(vertices: np.ndarray, faces: np.ndarray,
                      segments: Sequence[tuple[int, np.ndarray, np.ndarray]], n_bones: int, *,
                      heat_constant: float = 1.0, min_weight: float = 1e-6) -> np.ndarray:
    """Skinning weights by bone heat.

    Parameters
    ----------
    vertices : (N, 3) float64, metres, a closed manifold mesh
    faces : (F, 3) int64
    segments : sequence of ``(bone, a (3,), b (3,))``; a bone may own several segments (the palm)
    n_bones : int, number of weight columns
    heat_constant : float, Baran's ``c`` (1 in the paper)
    min_weight : float, weights below this are set to zero before renormalising

    Returns
    -------
    (N, n_bones) float64, non-negative, rows summing to 1

    Raises
    ------
    ValueError
        Bad shapes, or a bone index outside ``[0, n_bones)``.
    """
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"vertices/faces: expected (N, 3) and (F, 3), got {V.shape} and {F.shape}")
    dist = np.full((len(V), n_bones), np.inf)
    for bone, a, b in segments:
        if not 0 <= bone < n_bones:
            raise ValueError(f"segments: bone index {bone} outside [0, {n_bones})")
        dist[:, bone] = np.minimum(dist[:, bone], point_segment_distance(V, np.asarray(a, float),
                                                                         np.asarray(b, float)))
    nearest = np.argmin(dist, axis=1)
    d = np.maximum(dist[np.arange(len(V)), nearest], 1e-5)
    C = igl.cotmatrix(V, F)
    M = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI)
    m = M.diagonal()
    h = heat_constant / d ** 2
    A = (-C + sp.diags(m * h)).tocsc()
    P = np.zeros((len(V), n_bones))
    P[np.arange(len(V)), nearest] = 1.0
    rhs = (m * h)[:, None] * P
    lu = splu(A)
    W = lu.solve(rhs)
    W[W < min_weight] = 0.0
    s = W.sum(axis=1, keepdims=True)
    bad = s[:, 0] <= 0
    if np.any(bad):  # cannot happen for a connected mesh; fall back to the nearest bone
        W[bad] = P[bad]
        s[bad] = 1.0
    W /= s
    logger.debug("bone heat: %d vertices, %d bones, max row nnz %d", len(V), n_bones, int((W > 0).sum(1).max()))
    return W


def sparsify_weights(weights: np.ndarray, max_influences: int = 4) -> np.ndarray:
    """Keep the ``max_influences`` largest weights per vertex and renormalise; ``(N, B)`` float64."""
    W = np.asarray(weights, dtype=np.float64)
    if max_influences >= W.shape[1]:
        return W.copy()
    cut = np.partition(W, -max_influences, axis=1)[:, -max_influences][:, None]
    out = np.where(W >= cut, W, 0.0)
    return out / out.sum(axis=1, keepdims=True)
