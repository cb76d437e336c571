"""Energy terms of the deformation solve (paper Eq. 8–15) as residual blocks with sparse Jacobians.

The paper's energy (Eq. 8) is ``E = λ1 E_cont + λ2 E_silh + λ3 E_temp + λ4 E_rigid + λ5 E_reg`` with
λ1…λ5 = 5, 5, 1, 1, 2 (:class:`EnergyWeights`, in that order). Every term here is a sum of squared
residuals ``|r|²`` so that Gauss–Newton applies (Eq. 9, 12, 13 and 15 print the norm ``‖·‖``; we
square it, as Sumner et al. do for embedded deformation). The paper gives no units; ours:

* E_cont (Eq. 9), E_temp (Eq. 13), E_reg (Eq. 15): residuals in ``length_unit`` (default mm).
* E_silh (Eq. 12): residuals in pixels of the mask images.
* E_rigid (Eq. 14): the dimensionless column products, multiplied by a length (default the mean
  graph-node spacing in ``length_unit``) so that a strain ε costs about what E_reg charges for it;
  without that scale E_rigid would be ~L² ≈ 300 times weaker than E_reg and have no effect.

Readings of the paper: E_temp's ``v̂_last`` is taken as the previous frame's *deformed* vertices in the
object frame (the paper's wording, "the previous frame after the global transformation", would pull
towards the undeformed template); E_reg's ``ω(g_n, g_m)`` is 1 (Sumner et al.); E_rigid is Eq. 14 as
printed, which keeps ``AᵀA = I`` but not ``det A > 0`` (a reflection is a far-off minimum that damped
steps from the identity do not reach).

Each residual function returns ``(r, J)``: ``r`` (R,) float64 and ``J`` a scipy sparse (R, 12M)
matrix, ``d r / d x`` for the flattened node parameters (see :mod:`hmdo_geom.deform.graph`).
All geometry is in the object frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from hmdo_geom.deform.graph import EmbeddedDeformation

log = logging.getLogger(__name__)

__all__ = ["Term", "EnergyWeights", "TERM_ORDER", "contact_residuals", "temporal_residuals", "reg_residuals",
           "reg_jacobian", "rigid_residuals", "silhouette_residuals", "position_rows", "SilhouetteOptions",
           "MaskContours", "edge_faces", "hand_zones", "contour_correspondences"]


class Term(StrEnum):
    """The five terms of Eq. 8."""

    CONTACT = "contact"
    SILHOUETTE = "silhouette"
    TEMPORAL = "temporal"
    RIGID = "rigid"
    REG = "reg"


TERM_ORDER = (Term.CONTACT, Term.SILHOUETTE, Term.TEMPORAL, Term.RIGID, Term.REG)
"""Eq. 8's order: λ1 E_cont, λ2 E_silh, λ3 E_temp, λ4 E_rigid, λ5 E_reg."""


@dataclass(kw_only=True, frozen=True)
class EnergyWeights:
    """λ1…λ5 of Eq. 8, by the paper's order (defaults are the paper's 5, 5, 1, 1, 2).

    Attributes
    ----------
    contact : λ1, E_cont (Eq. 9)
    silhouette : λ2, E_silh (Eq. 12)
    temporal : λ3, E_temp (Eq. 13)
    rigid : λ4, E_rigid (Eq. 14)
    reg : λ5, E_reg (Eq. 15)
    """

    contact: float = 5.0
    silhouette: float = 5.0
    temporal: float = 1.0
    rigid: float = 1.0
    reg: float = 2.0

    def __post_init__(self) -> None:
        for t in TERM_ORDER:
            w = getattr(self, t.value)
            if not (np.isfinite(w) and w >= 0):
                raise ValueError(f"EnergyWeights.{t.value}: got {w}, expected a finite weight >= 0")

    def of(self, term: Term | str) -> float:
        return float(getattr(self, Term(term).value))


def position_rows(model: EmbeddedDeformation, vertex_ids: np.ndarray | None):
    """Rows of the vertex Jacobian for ``vertex_ids`` (all when None): a (3P, 12M) sparse matrix and the offsets."""
    if vertex_ids is None:
        return model.jacobian, model.offset
    ids = np.asarray(vertex_ids, dtype=np.int64)
    rows = (3 * ids[:, None] + np.arange(3)[None, :]).ravel()
    return model.jacobian[rows], model.offset[rows]


def contact_residuals(model: EmbeddedDeformation, x: np.ndarray, targets: np.ndarray,
                      vertex_ids: np.ndarray | None = None, *, unit: float = 1e-3):
    """E_cont (Eq. 9): ``(ṽ_i − v_target_i) / unit`` for the chosen vertices.

    Parameters
    ----------
    model : EmbeddedDeformation
    x : (M, 12) float64 node parameters
    targets : (N, 3) float64, metres, object frame (a target per template vertex)
    vertex_ids : (P,) int64, optional, the vertices that enter the term (default all)
    unit : float, metres per residual unit
    """
    J, b = position_rows(model, vertex_ids)
    tgt = targets if vertex_ids is None else targets[np.asarray(vertex_ids, dtype=np.int64)]
    r = (J @ x.ravel() + b - np.asarray(tgt, dtype=np.float64).ravel()) / unit
    return r, J * (1.0 / unit)


def temporal_residuals(model: EmbeddedDeformation, x: np.ndarray, previous: np.ndarray, *, unit: float = 1e-3):
    """E_temp (Eq. 13): ``(ṽ_i − v_last_i) / unit`` over all vertices; ``previous`` (N, 3) metres, object frame."""
    return contact_residuals(model, x, previous, None, unit=unit)


def reg_jacobian(model: EmbeddedDeformation, *, unit: float = 1e-3, edge_weights: np.ndarray | None = None):
    """Constant Jacobian of :func:`reg_residuals` (E_reg is linear in the parameters): (3·2E, 12M) sparse."""
    from scipy.sparse import csr_matrix

    de = model.directed_edges()
    m, n = de[:, 0], de[:, 1]
    d = model.nodes[n] - model.nodes[m]  # (E2, 3)
    w = np.ones(len(de)) if edge_weights is None else np.sqrt(np.concatenate([edge_weights, edge_weights]))
    rows, cols, vals = [], [], []
    e_idx = np.arange(len(de))
    for r in range(3):
        row = 3 * e_idx + r
        for c in range(3):  # d r / d A_m[r, c] = d_c
            rows.append(row)
            cols.append(12 * m + 3 * r + c)
            vals.append(w * d[:, c])
        rows += [row, row]
        cols += [12 * m + 9 + r, 12 * n + 9 + r]
        vals += [w, -w]
    J = csr_matrix((np.concatenate(vals) / unit, (np.concatenate(rows), np.concatenate(cols))),
                   shape=(3 * len(de), model.n_params))
    return J


def reg_residuals(model: EmbeddedDeformation, x: np.ndarray, *, unit: float = 1e-3, jacobian=None,
                  edge_weights: np.ndarray | None = None):
    """E_reg (Eq. 15): for every directed neighbour edge (m → n), ``√ω [A_m (g_n − g_m) + g_m + t_m − g_n − t_n]``.

    ``ω`` (the paper's ω(g_n, g_m)) is 1 unless ``edge_weights`` (E,) is given. Residuals in ``unit``.
    Pass ``jacobian`` (from :func:`reg_jacobian`) to reuse the constant matrix.
    """
    J = jacobian if jacobian is not None else reg_jacobian(model, unit=unit, edge_weights=edge_weights)
    p = model.node_predictions(x)
    if edge_weights is not None:
        p = p * np.sqrt(np.concatenate([edge_weights, edge_weights]))[:, None]
    return p.ravel() / unit, J


def rigid_residuals(x: np.ndarray, *, scale: float = 1.0):
    """E_rigid (Eq. 14): per node ``a1·a2, a1·a3, a2·a3, 1 − a1·a1, 1 − a2·a2, 1 − a3·a3`` (``a_i`` columns of A).

    Parameters
    ----------
    x : (M, 12) float64 node parameters
    scale : float, multiplies every residual (a length in residual units; see the module docstring)

    Returns
    -------
    r : (6M,) float64 and J : (6M, 12M) sparse
    """
    from scipy.sparse import csr_matrix

    M = len(x)
    A = x[:, :9].reshape(M, 3, 3)
    cols_a = [A[:, :, c] for c in range(3)]  # column vectors (M, 3)
    pairs = [(0, 1), (0, 2), (1, 2)]
    r = np.empty((M, 6))
    rows, cols, vals = [], [], []
    base = 12 * np.arange(M)
    for q, (i, j) in enumerate(pairs):
        r[:, q] = np.einsum("mr,mr->m", cols_a[i], cols_a[j])
        for rr in range(3):  # d(a_i · a_j)/dA[rr, i] = A[rr, j]; /dA[rr, j] = A[rr, i]
            rows += [6 * np.arange(M) + q] * 2
            cols += [base + 3 * rr + i, base + 3 * rr + j]
            vals += [A[:, rr, j], A[:, rr, i]]
    for i in range(3):
        r[:, 3 + i] = 1.0 - np.einsum("mr,mr->m", cols_a[i], cols_a[i])
        for rr in range(3):
            rows.append(6 * np.arange(M) + 3 + i)
            cols.append(base + 3 * rr + i)
            vals.append(-2.0 * A[:, rr, i])
    J = csr_matrix((np.concatenate(vals) * scale, (np.concatenate(rows), np.concatenate(cols))),
                   shape=(6 * M, 12 * M))
    return r.ravel() * scale, J


def silhouette_residuals(model: EmbeddedDeformation, x: np.ndarray, vertex_ids: np.ndarray,
                         targets_px: np.ndarray, cameras, camera_index: np.ndarray, *, step: float = 1e-6,
                         factored: bool = False):
    """E_silh (Eq. 12): ``P_n(ṽ_i) − c_{i,n}`` in pixels for each contour correspondence.

    Parameters
    ----------
    model : EmbeddedDeformation
    x : (M, 12) float64
    vertex_ids : (C,) int64, contour vertices
    targets_px : (C, 2) float64, their mask-contour points (pixels, OpenCV origin)
    cameras : sequence of Camera whose ``R, t`` are **cam_from_object** (compose the rig with the pose)
    camera_index : (C,) int64, the camera of each correspondence
    step : float, metres, central-difference step of the projection's 3×2 derivative (lens distortion
        included); the chain through the ED map is analytic

    factored : bool, return J as the pair ``(S, J_v)`` with ``J = S @ J_v`` (S: (2C, 3U), the projection
        derivatives over the U distinct contour vertices; J_v: the ED Jacobian's (3U, 12M) rows of those
        vertices) so that products need not form J

    Returns
    -------
    r : (2C,) float64 pixels and J : (2C, 12M) sparse (or the pair)
    """
    from scipy.sparse import csr_matrix

    ids = np.asarray(vertex_ids, dtype=np.int64)
    C = len(ids)
    if C == 0:
        return np.zeros(0), csr_matrix((0, model.n_params))
    V = model.apply_linear(x)[ids]
    uv = np.empty((C, 2))
    D = np.empty((C, 2, 3))  # d uv / d X_object
    for ci in np.unique(camera_index):
        sel = np.flatnonzero(camera_index == ci)
        cam = cameras[int(ci)]
        P = V[sel]
        shifts = np.concatenate([np.zeros((1, 3)), step * np.eye(3), -step * np.eye(3)])  # one call per camera
        q = cam.project((P[None, :, :] + shifts[:, None, :]).reshape(-1, 3))[0].reshape(7, len(sel), 2)
        uv[sel] = q[0]
        D[sel] = np.transpose((q[1:4] - q[4:7]) / (2 * step), (1, 2, 0))
    r = (uv - targets_px).ravel()
    # S (2C, 3U) over the U distinct contour vertices: block D_j at rows (2j, 2j+1), columns of ids[j];
    # J_v's rows of those vertices only (a vertex seen on the contour of several views appears once)
    uids, inv = np.unique(ids, return_inverse=True)
    rows = np.repeat(2 * np.arange(C)[:, None] + np.arange(2)[None, :], 3, axis=1).ravel()
    cols = np.tile(3 * inv[:, None] + np.arange(3)[None, :], (1, 2)).ravel()
    S = csr_matrix((D.ravel(), (rows, cols)), shape=(2 * C, 3 * len(uids)))
    Jv = model.jacobian[(3 * uids[:, None] + np.arange(3)[None, :]).ravel()]
    if factored:
        return r, (S, Jv)
    return r, (S @ Jv).tocsr()


# -- silhouette correspondences (Eq. 12's C, N(v) and c_{v,n}) ------------------------------------------
@dataclass(kw_only=True, frozen=True)
class SilhouetteOptions:
    """How contour correspondences are found (re-found every iteration).

    Attributes
    ----------
    max_distance_px : float, a contour vertex whose nearest mask-contour pixel is farther is dropped
    visibility_tolerance : float, metres, a rim vertex is visible when nothing (object or hand) lies in
        front of it closer than this
    hand_margin_px : int, mask-contour pixels this close to the hand's projection are occlusion
        boundaries, not object contour, and take no correspondence
    min_mask_pixels : int, views whose mask has fewer pixels are skipped
    deadband_px : float, pixels: a mask places the contour no better than about half a pixel, so a contour
        vertex within this of its target takes no correspondence and a farther one's target moves this much
        towards it (the residual is the distance beyond the band). Without it the term fits the masks'
        pixel staircase: measured on the deformation benchmark with true poses, where the rigidly posed
        template already projects within a pixel, it costs 0.1 mm of vertex error and 0.1 points of mIoU.
    outer_probe_px : float, pixels: a visible rim vertex takes a correspondence only when the object is absent
        this far beyond it along its projected normal (an outer silhouette, not a fold inside the mask whose
        nearest mask contour belongs to another part); 0 keeps every visible rim vertex
    """

    max_distance_px: float = 10.0
    visibility_tolerance: float = 0.002
    hand_margin_px: int = 3
    min_mask_pixels: int = 50
    deadband_px: float = 0.5
    outer_probe_px: float = 2.0


class MaskContours:
    """Nearest mask-contour pixel of every pixel, per view, by a labelled distance transform (one frame).

    Parameters
    ----------
    masks : sequence of (H, W) bool/uint8 arrays or None (a view without a mask), one per camera
    options : SilhouetteOptions, optional
    """

    def __init__(self, masks, options: SilhouetteOptions | None = None) -> None:
        import cv2

        o = options or SilhouetteOptions()
        self.views: list[tuple | None] = []  # (dist, labels, lut, (x0, y0) of the crop) per view
        for m in masks:
            if m is None or int(np.count_nonzero(m)) < o.min_mask_pixels:
                self.views.append(None)
                continue
            full = np.asarray(m) > 0
            # the transform runs on the mask's bounding box grown by more than max_distance_px: a pixel
            # outside it is farther than that from every contour pixel (its correspondence is dropped)
            rows, cols = np.flatnonzero(full.any(axis=1)), np.flatnonzero(full.any(axis=0))
            pad = int(np.ceil(o.max_distance_px)) + 2
            y0, x0 = max(int(rows[0]) - pad, 0), max(int(cols[0]) - pad, 0)
            y1, x1 = min(int(rows[-1]) + pad + 1, full.shape[0]), min(int(cols[-1]) + pad + 1, full.shape[1])
            mk = full[y0:y1, x0:x1].astype(np.uint8)
            cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))  # contour: pixels with an outside 4-neighbour
            inner = mk & (1 - cv2.erode(mk, cross, borderType=cv2.BORDER_REPLICATE))
            src = np.where(inner > 0, 0, 255).astype(np.uint8)
            dist, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
            rr, cc = np.nonzero(src == 0)
            # a pixel is in the mask when its centre is: the silhouette crosses the segment between an inner
            # contour pixel's centre and an outside neighbour's somewhere along it, on average at its midpoint.
            # Each target is the mean of those midpoints over the pixel's outside 4-neighbours (its outside
            # diagonal neighbours where it has none); the pixel centres alone would shrink the object by
            # about half a pixel.
            lut = np.zeros((int(labels.max()) + 1, 2))
            lut[labels[rr, cc]] = np.stack([cc + x0, rr + y0], axis=1) + _crack_offsets(mk, rr, cc)  # (u, v) px
            self.views.append((dist, labels, lut, (x0, y0)))

    def nearest(self, view: int, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest contour pixel (P, 2) and its distance (P,) pixels (inf outside the image / no mask, and
        beyond ``max_distance_px`` + 2 pixels of the mask's bounding box)."""
        out = np.full((len(uv), 2), np.nan)
        d = np.full(len(uv), np.inf)
        v = self.views[view]
        if v is None or len(uv) == 0:
            return out, d
        dist, labels, lut, (x0, y0) = v
        h, w = dist.shape
        c = np.rint(uv).astype(np.int64) - np.array([x0, y0])
        ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        out[ok] = lut[labels[c[ok, 1], c[ok, 0]]]
        d[ok] = np.linalg.norm(out[ok] - uv[ok], axis=1)
        return out, d


def _crack_offsets(mask: np.ndarray, rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
    """(P, 2) (du, dv) pixels from the centres of mask pixels (rr, cc) to the mean midpoint towards their
    outside 4-neighbours (diagonal neighbours where no 4-neighbour is outside; the image border is not
    outside)."""
    pad = np.pad(np.asarray(mask) > 0, 1, mode="edge")
    off = np.zeros((len(rr), 2))
    for steps in (((1, 0), (-1, 0), (0, 1), (0, -1)), ((1, 1), (1, -1), (-1, 1), (-1, -1))):
        todo = ~off.any(axis=1)
        acc, n = np.zeros((len(rr), 2)), np.zeros(len(rr))
        for du, dv in steps:
            out = todo & ~pad[rr + 1 + dv, cc + 1 + du]
            acc[out] += (0.5 * du, 0.5 * dv)
            n += out
        has = n > 0
        off[has] = acc[has] / n[has, None]
    return off


def edge_faces(faces: np.ndarray) -> np.ndarray:
    """Unique edges with their two faces: (E, 4) int64 rows ``[v0, v1, f0, f1]`` (a boundary edge repeats f0)."""
    F = np.asarray(faces, dtype=np.int64)
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    fid = np.tile(np.arange(len(F)), 3)
    key = np.sort(he, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, fid = key[order], fid[order]
    first = np.ones(len(key), bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, len(key)))
    f1 = np.where(counts > 1, fid[np.minimum(starts + 1, len(key) - 1)], fid[starts])
    return np.stack([key[starts, 0], key[starts, 1], fid[starts], f1], axis=1)


def hand_zones(cameras, hand_vertices: np.ndarray, sizes_wh, margin_px: int) -> list[np.ndarray | None]:
    """Per view, (H, W) bool pixels within ``margin_px`` of the projected hand vertices (None: no hand)."""
    import cv2

    out = []
    for cam, (w, h) in zip(cameras, sizes_wh, strict=True):
        if hand_vertices is None or len(hand_vertices) == 0:
            out.append(None)
            continue
        uv, z = cam.project(hand_vertices)
        c = np.rint(uv[z > 0]).astype(np.int64)
        ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        zone = np.zeros((h, w), np.uint8)
        zone[c[ok, 1], c[ok, 0]] = 1
        k = 2 * int(margin_px) + 1
        out.append(cv2.dilate(zone, np.ones((k, k), np.uint8)) > 0)
    return out


def contour_correspondences(vertices: np.ndarray, faces: np.ndarray, edges4: np.ndarray, cameras,
                            contours: MaskContours, zones, occluder=None,
                            options: SilhouetteOptions | None = None):
    """Contour vertices of the current mesh in every view and their nearest mask-contour points.

    A vertex is on the projected contour of view n when it ends a rim edge (one adjacent face towards
    the camera, one away) and the ray from the camera centre reaches it unblocked (by the object itself
    or the hand). Its correspondence ``c_{v,n}`` is the nearest mask-contour pixel (distance transform),
    kept when within ``max_distance_px`` and not on a hand-occlusion boundary.

    Parameters
    ----------
    vertices : (N, 3) float64, metres, current deformed vertices, object frame
    faces : (F, 3) int64
    edges4 : (E, 4) int64 from :func:`edge_faces`
    cameras : sequence of Camera with ``R, t`` = cam_from_object
    contours : MaskContours of this frame (same camera order)
    zones : list of (H, W) bool or None from :func:`hand_zones`
    occluder : RayCaster or None, the hand in the object frame
    options : SilhouetteOptions

    Returns
    -------
    vertex_ids (C,) int64, targets_px (C, 2) float64, camera_index (C,) int64
    """
    from hmdo_geom.mesh.rays import RayCaster
    from hmdo_geom.mesh.trimesh import TriMesh

    o = options or SilhouetteOptions()
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    centroid = (a + b + c) / 3.0
    ids_all, tg_all, cam_all = [], [], []
    for ci, cam in enumerate(cameras):
        if contours.views[ci] is None:
            continue
        centre = cam.center
        front = np.einsum("fi,fi->f", fn, centre[None, :] - centroid) > 0
        rim = front[edges4[:, 2]] != front[edges4[:, 3]]
        mark = np.zeros(len(vertices), bool)  # the ends of the rim edges, ascending (np.unique's, faster)
        mark[edges4[rim, :2].ravel()] = True
        vid = np.flatnonzero(mark)
        if len(vid) == 0:
            continue
        uv, z = cam.project(vertices[vid])
        tgt, dist = contours.nearest(ci, uv)
        keep = (z > 0) & (dist <= o.max_distance_px) & (dist > o.deadband_px)
        tgt[keep] += o.deadband_px * (uv[keep] - tgt[keep]) / dist[keep, None]
        zone = zones[ci] if zones is not None else None
        if zone is not None and keep.any():
            tp = np.rint(tgt[keep]).astype(np.int64)
            keep[np.flatnonzero(keep)[zone[tp[:, 1], tp[:, 0]]]] = False
        if not keep.any():
            continue
        ids_all.append(vid[keep])
        tg_all.append(tgt[keep])
        cam_all.append(np.full(int(keep.sum()), ci, dtype=np.int64))
    if not ids_all:
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64)
    vid, tgt, cam = np.concatenate(ids_all), np.concatenate(tg_all), np.concatenate(cam_all)
    # visibility of every view's candidates in one ray cast per body (a ray from the camera centre)
    origin = np.stack([c.center for c in cameras])[cam]
    d = vertices[vid] - origin
    length = np.linalg.norm(d, axis=1)
    slack = 1.0 - o.visibility_tolerance / np.maximum(length, 1e-9)
    caster = RayCaster(TriMesh(vertices=vertices, faces=faces))
    vis = caster.cast(origin, d).t_hit >= slack
    if occluder is not None:
        vis &= ~(occluder.cast(origin, d).t_hit < slack)
    if o.outer_probe_px > 0 and vis.any():
        vis[np.flatnonzero(vis)[~_on_outer_silhouette(vertices, faces, fn, vid[vis], cam[vis], cameras, caster,
                                                      o.outer_probe_px)]] = False
    return vid[vis], tgt[vis], cam[vis]


def _on_outer_silhouette(vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray, vid: np.ndarray,
                         cam: np.ndarray, cameras, caster, probe_px: float) -> np.ndarray:
    """(C,) bool: the object is absent ``probe_px`` beyond each rim vertex along its projected normal.

    A rim vertex's normal is perpendicular to the viewing ray, so its projection points away from the
    object across an outer silhouette; across a fold inside the mask (an ear in front of the head) the
    object goes on there, and the mask contour nearest to such a vertex belongs to another part.
    """
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], face_normals)  # area-weighted vertex normals
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    out = np.ones(len(vid), dtype=bool)
    for ci in np.unique(cam).tolist():
        sel = np.flatnonzero(cam == ci)
        X = vertices[vid[sel]]
        c = cameras[ci]
        step = 1e-3 * np.linalg.norm(X - c.center, axis=1, keepdims=True)  # ~1 mrad off the ray
        uv0, _ = c.project(X)
        uv1, _ = c.project(X + step * n[vid[sel]])
        d2 = uv1 - uv0
        ln = np.linalg.norm(d2, axis=1)
        ok = ln > 1e-6
        if not ok.any():
            continue
        probe = uv0[ok] + probe_px * d2[ok] / ln[ok, None]
        o3, dirs = c.pixel_rays(probe)
        out[sel[ok]] = ~caster.cast(o3, dirs).hit
    return out
