"""Multi-part inputs: which shells touch, how thin they are, which faces bound their union.

A model made of separate shells that touch or interpenetrate (a toy car's body, wheels and axles; a
snowman of overlapping spheres; CAD exports) has to become *one* surface: the boundary of the union of
the parts' solids. :func:`find_parts` labels the edge-connected shells, keeps those with a noticeable
share of the area, and joins two parts when their surfaces come within a tolerance of each other or
one holds points of the other (nested or interpenetrating); the parts joined (directly or through
others) to the largest one form the model. :func:`part_thickness` measures each part by casting rays
inward along its normals (Open3D ``RaycastingScene``), :func:`union_voxel_size` picks the voxel from
the thinnest part within a memory budget, and :func:`outer_faces` keeps the faces on the union's
boundary (a face buried inside another part has the solid on both sides: generalised winding number
> 1/2 just in front of and just behind it).
The volumetric pass of :mod:`template_builder.repair` then voxelises the union, reduces it to genus 0
and extracts its boundary with the distance to the outer faces as the level-set field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class Parts:
    """The shells of a mesh and which of them form one model (see :func:`find_parts`).

    Attributes
    ----------
    labels : (F,) int64
        Part of each face, 0 … ``n_parts - 1``, in decreasing order of area.
    area : (P,) float64, square metres
    joined : (P,) bool
        Parts connected to the largest one through touching or overlapping parts (the largest included).
    """

    labels: np.ndarray
    area: np.ndarray
    joined: np.ndarray

    @property
    def n_parts(self) -> int:
        return int(len(self.area))

    @property
    def n_joined(self) -> int:
        return int(self.joined.sum())

    @property
    def is_multipart(self) -> bool:
        """True when at least two parts touch or overlap: the union, not the largest part, is the model."""
        return self.n_joined >= 2


def face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F,) float64 triangle areas, square metres."""
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def face_components(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F,) int64 edge-connected component of each face, numbered by decreasing area.

    Parameters
    ----------
    v : (N, 3) float64, metres
    f : (F, 3) int64
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(f) == 0:
        return np.zeros(0, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    fid = np.tile(np.arange(len(f)), 3)
    key = e[:, 0] * np.int64(len(v)) + e[:, 1]
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    a, b = fid[order[:-1][same]], fid[order[1:][same]]
    g = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(len(f), len(f)))
    n, lab = connected_components(g, directed=False)
    area = np.bincount(lab, weights=face_areas(v, f), minlength=n)
    rank = np.empty(n, dtype=np.int64)
    rank[np.argsort(-area, kind="stable")] = np.arange(n)
    return rank[lab]


def _touching(v: np.ndarray, f: np.ndarray, labels: np.ndarray, idx: list[int], tol: float) -> np.ndarray:
    """(P, P) bool over ``idx``: surfaces within ``tol``, or one part's solid holding points of the other.

    Tested points: each part's vertices and face centres. Overlap is "any tested point of one part inside the
    other" (winding number > 1/2), which covers nesting and interpenetration alike; testing one point only
    missed a wheel cutting 1 cm into a car's body whose nearest vertex lay 0.6 mm off the body's side.
    """
    import igl

    k = len(idx)
    adj = np.eye(k, dtype=bool)
    pts = [np.concatenate([v[np.unique(f[labels == i])], v[f[labels == i]].mean(axis=1)]) for i in idx]
    for a, i in enumerate(idx):
        fi = np.ascontiguousarray(f[labels == i], dtype=np.int64)
        for b in range(k):
            if b == a or adj[a, b]:
                continue
            d2, _, _ = igl.point_mesh_squared_distance(pts[b], v, fi)
            inside = bool((np.abs(np.asarray(igl.fast_winding_number(v, fi, pts[b]))) > 0.5).any())
            adj[a, b] = adj[b, a] = bool(np.min(d2) <= tol * tol) or inside
    return adj


def find_parts(v: np.ndarray, f: np.ndarray, *, contact_tolerance: float, min_area_fraction: float,
               max_parts: int = 64) -> Parts:
    """Label the shells of a mesh and find those that form one model with the largest.

    Parameters
    ----------
    v : (N, 3) float64, metres
    f : (F, 3) int64
    contact_tolerance : float, metres
        Two parts touch when a vertex or face centre of one is this close to the other's surface (they
        overlap when one of them lies inside the other's solid).
    min_area_fraction : float
        Parts with less than this share of the total area are never joined (specks, fusion noise).
    max_parts : int
        Only the largest this many parts are tested for contact.

    Returns
    -------
    Parts
    """
    from scipy.sparse.csgraph import connected_components

    labels = face_components(v, f)
    area = np.bincount(labels, weights=face_areas(v, f)) if len(f) else np.zeros(0)
    joined = np.zeros(len(area), dtype=bool)
    if len(area):
        joined[0] = True
    big = [int(i) for i in np.nonzero(area >= min_area_fraction * area.sum())[0][:max_parts]]
    if len(big) >= 2:
        _, comp = connected_components(_touching(v, f, labels, big, contact_tolerance), directed=False)
        joined[np.asarray(big)[comp == comp[0]]] = True
    return Parts(labels=labels, area=area, joined=joined)


def orient_parts_outward(v: np.ndarray, f: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(F, 3) int64 faces with every part of negative signed volume flipped (so winding numbers add up)."""
    vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])) / 6.0
    neg = np.bincount(labels, weights=vol) < 0
    out = f.copy()
    flip = neg[labels]
    out[flip] = out[flip][:, ::-1]
    return out


def part_thickness(v: np.ndarray, f: np.ndarray, labels: np.ndarray, parts: list[int], *,
                   n_rays: int = 4000, quantile: float = 0.2, seed: int = 0) -> np.ndarray:
    """Thickness of each part: a low quantile of inward ray lengths from area-uniform surface samples.

    Rays start on the part (just inside it) and run against its own outward normals; a ray that leaves
    the part through a hole is ignored. Outward orientation is assumed (:func:`orient_parts_outward`).

    Returns
    -------
    (len(parts),) float64, metres (``inf`` for a part no ray crossed)
    """
    import open3d as o3d

    rng = np.random.default_rng(seed)
    out = np.full(len(parts), np.inf)
    for k, i in enumerate(parts):
        fi = f[labels == i]
        a = face_areas(v, fi)
        if a.sum() <= 0:
            continue
        tri = v[fi[rng.choice(len(fi), size=n_rays, p=a / a.sum())]]
        r1, r2 = np.sqrt(rng.random(n_rays))[:, None], rng.random(n_rays)[:, None]
        p = (1 - r1) * tri[:, 0] + r1 * (1 - r2) * tri[:, 1] + r1 * r2 * tri[:, 2]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(v.astype(np.float32), fi.astype(np.uint32))
        eps = 1e-6 * float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
        rays = np.concatenate([p - eps * nrm, -nrm], axis=1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
        t = t[np.isfinite(t)] + eps
        if len(t):
            out[k] = float(np.quantile(t, quantile))
    return out


def union_voxel_size(lo: np.ndarray, hi: np.ndarray, min_thickness: float, *, voxel_resolution: int,
                     voxels_per_thickness: float, max_voxels: int, pad_voxels: int) -> tuple[float, bool]:
    """Voxel edge for the union: ``min(longest / resolution, thinnest / per-thickness)``, within a budget.

    Parameters
    ----------
    lo, hi : (3,) metres, bounding box
    min_thickness : float, metres (``inf``: no constraint)
    voxel_resolution : int, voxels along the longest side at least
    voxels_per_thickness : float, voxels across the thinnest part aimed at
    max_voxels : int, grid size allowed (memory budget)
    pad_voxels : int, voxels added on each side of the box

    Returns
    -------
    h : float, metres
    capped : bool, True when the budget (not the thickness) set ``h``
    """
    ext = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
    h = min(float(ext.max()) / voxel_resolution, min_thickness / voxels_per_thickness)

    def count(hh: float) -> float:
        return float(np.prod(np.ceil(ext / hh) + 2 * pad_voxels + 2))

    if count(h) <= max_voxels:
        return h, False
    lo_h, hi_h = h, float(ext.max())
    for _ in range(40):  # bisection on the voxel size for the budget
        mid = 0.5 * (lo_h + hi_h)
        lo_h, hi_h = (lo_h, mid) if count(mid) <= max_voxels else (mid, hi_h)
    return hi_h, True


def _lattice_points(tri: np.ndarray, spacing: float, max_div: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Points strictly inside each triangle on a barycentric lattice of about ``spacing`` metres.

    Returns (P, 3) points and (P,) int64 the triangle of each.
    """
    longest = np.max([np.linalg.norm(tri[:, (k + 1) % 3] - tri[:, k], axis=1) for k in range(3)], axis=0)
    m = np.clip(np.ceil(longest / spacing), 1, max_div).astype(np.int64)
    pts, owner = [], []
    for mi in np.unique(m):
        k = np.nonzero(m == mi)[0]
        bary = np.array([(i + 1 / 3, j + 1 / 3) for i in range(mi) for j in range(mi - i)], dtype=np.float64) / mi
        t = tri[k]
        p = t[:, None, 0] + bary[None, :, :1] * (t[:, None, 1] - t[:, None, 0]) \
            + bary[None, :, 1:] * (t[:, None, 2] - t[:, None, 0])
        pts.append(p.reshape(-1, 3))
        owner.append(np.repeat(k, len(bary)))
    return np.concatenate(pts), np.concatenate(owner)


def outer_faces(v: np.ndarray, f: np.ndarray, offset: float, spacing: float | None = None) -> np.ndarray:
    """(F,) bool: faces on the boundary of the union of the solids that ``(v, f)`` encloses.

    A face is kept when, at one of its test points (a barycentric lattice of about ``spacing`` metres,
    default ``4 offset``, at most 528 points a face), the winding number of the whole mesh is below 1/2
    on one side (``offset`` metres along the normal, either way): buried faces, inside another part,
    have the solid on both sides; a face crossing into another part keeps its outer piece.
    """
    import igl

    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    p, owner = _lattice_points(tri, spacing or 4.0 * offset)
    q = np.concatenate([p + offset * nrm[owner], p - offset * nrm[owner]])
    vv, ff = np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int64)
    w = np.abs(np.asarray(igl.fast_winding_number(vv, ff, np.ascontiguousarray(q)))).reshape(2, -1)
    out = np.zeros(len(f), dtype=bool)
    out[owner[(w < 0.5).any(axis=0)]] = True
    return out


def visible_surface_distances(out, parts_mesh, *, n_samples: int = 30000, seed: int = 0) -> dict:
    """Distances between a repaired surface and the *visible* input: the boundary of the parts' union.

    The plain symmetric distance (:func:`template_builder.report.surface_distances`) also counts the
    input's buried surfaces (a wheel's face inside the body), which no single surface can pass through;
    here the input samples are those on the union's boundary (winding number of the outward-oriented
    parts below 1/2 just off the surface on one side); output points are measured to the whole input.

    Parameters
    ----------
    out, parts_mesh : TriMesh
        The repaired surface and the multi-part input, metres.

    Returns
    -------
    dict, metres
        ``in_to_out_mean``, ``in_to_out_max``, ``out_to_in_mean``, ``out_to_in_max``, ``mean`` (average of
        the two means), ``max`` (Hausdorff), ``visible_fraction`` (share of the input area on the boundary).
    """
    import igl

    from hmdo_geom.mesh.trimesh import TriMesh
    from template_builder.report import sample_surface, surface_distances

    v = np.ascontiguousarray(parts_mesh.vertices, dtype=np.float64)
    f = orient_parts_outward(v, parts_mesh.faces, face_components(v, parts_mesh.faces))
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    eps = 1e-4 * diag
    p = sample_surface(TriMesh(vertices=v, faces=f), n_samples, seed=seed)
    _, fid, _ = igl.point_mesh_squared_distance(p, v, np.ascontiguousarray(f, dtype=np.int64))
    tri = v[f[np.asarray(fid, dtype=np.int64)]]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    w = np.abs(np.asarray(igl.fast_winding_number(v, np.ascontiguousarray(f, dtype=np.int64),
                                                  np.concatenate([p + eps * nrm, p - eps * nrm]))))
    vis = (w.reshape(2, -1) < 0.5).any(axis=0)
    d2, _, _ = igl.point_mesh_squared_distance(p[vis], np.ascontiguousarray(out.vertices, dtype=np.float64),
                                               np.ascontiguousarray(out.faces, dtype=np.int64))
    dio = np.sqrt(np.maximum(np.asarray(d2), 0.0))
    doi = surface_distances(out, TriMesh(vertices=v, faces=f), n_samples=n_samples, seed=seed)
    return {"in_to_out_mean": float(dio.mean()), "in_to_out_max": float(dio.max()),
            "out_to_in_mean": doi["a_to_b_mean"], "out_to_in_max": doi["a_to_b_max"],
            "mean": float(0.5 * (dio.mean() + doi["a_to_b_mean"])), "max": float(max(dio.max(), doi["a_to_b_max"])),
            "visible_fraction": float(vis.mean())}
