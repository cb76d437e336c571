"""Evaluation metrics of the reconstruction (paper §5): mask IoU, hand–object intersection volume,
penetration depth, vertex and joint errors, jitter and contact ratio.

- :func:`mask_iou` renders the object's **visible** silhouette in each view by ray casting (the hand,
  when given, occludes it) at the masks' resolution and compares it with the masks; the paper's mIoU
  is the mean of these per-view values (over views and frames).
- :func:`intersection_volume_cm3` is the hand–object *intersection volume* of Hasson et al. (CVPR 2019,
  "Learning joint reconstruction of hands and manipulated objects", ObMan), used as "Inter." in the
  paper's Table 3: both meshes are voxelised and the volume of the voxels inside both is reported.
  Here the voxel centres of a regular grid over the intersection of the two bounding boxes are tested
  against each mesh by ray parity (Open3D occupancy); the default voxel is 1 mm (Hasson et al. used
  0.5 cm voxels for their coarse ObMan meshes; pass ``voxel_mm=5`` to match them). Blocks of 8³ voxels
  wholly inside or outside a mesh are decided from their centre's distance to its surface, so only
  blocks near a surface are voxelised: the same count as testing every voxel, ~10× faster on a squeeze
  frame of the synthetic tiger (1.1 M voxels: 0.37 s against 4.4 s on the shared 2-core machine).
- :func:`penetration_depth_mm`: the deepest point of either surface inside the other.
- :func:`vertex_error_mm`, :func:`joint_error_mm`: Euclidean errors in millimetres.
- :func:`jitter_acceleration`: mean norm of the second finite difference, in mm/s².
- :func:`contact_ratio`: fraction of frames in contact; :func:`hand_contact_fraction`: fraction of hand
  vertices in contact in one frame.

Every function takes metres (world frame) and states its output unit in its name or docstring.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

__all__ = [
    "camera_rays",
    "projection_roi",
    "render_silhouette",
    "mask_iou",
    "intersection_volume_cm3",
    "penetration_depth_mm",
    "vertex_error_mm",
    "folded_vertices",
    "displaced_region",
    "joint_error_mm",
    "jitter_acceleration",
    "contact_ratio",
    "hand_contact_fraction",
]


def _as_meshes(mesh_or_meshes: TriMesh | Sequence[TriMesh], what: str) -> list[TriMesh]:
    meshes = [mesh_or_meshes] if isinstance(mesh_or_meshes, TriMesh) else list(mesh_or_meshes)
    if not meshes:
        raise ValueError(f"{what}: expected a TriMesh or a non-empty sequence of them, got an empty sequence")
    for i, m in enumerate(meshes):
        if not isinstance(m, TriMesh):
            raise ValueError(f"{what}[{i}]: expected a TriMesh, got {type(m).__name__}")
    return meshes


def _camera_at(camera: Camera, size_wh: tuple[int, int]) -> Camera:
    """``camera`` rescaled to an image of ``size_wh`` (same aspect ratio expected)."""
    w, h = camera.size_wh
    if (w, h) == tuple(size_wh):
        return camera
    f = size_wh[0] / w
    if abs(h * f - size_wh[1]) > 1.0:
        raise ValueError(
            f"camera {camera.name!r}: size_wh {camera.size_wh} does not scale to the mask size {tuple(size_wh)} "
            "(different aspect ratio)"
        )
    return camera.scaled(f)


def render_silhouette(mesh_or_meshes: TriMesh | Sequence[TriMesh], camera: Camera, *,
                      occluder: TriMesh | None = None, size_wh: tuple[int, int] | None = None) -> np.ndarray:
    """Visible silhouette of a mesh in one camera, by ray casting one ray per pixel centre.

    Parameters
    ----------
    mesh_or_meshes : TriMesh or sequence of TriMesh, metres, world frame
        The object (several meshes are rendered together as one object).
    camera : Camera
        Distortion is honoured (rays through the distorted pixel centres).
    occluder : TriMesh, optional, world frame
        A body (the hand) that hides the object where it is hit first.
    size_wh : (W, H), optional
        Render size (the camera is rescaled to it); default the camera's.

    Returns
    -------
    mask : (H, W) bool
    """
    meshes = _as_meshes(mesh_or_meshes, "mesh_or_meshes")
    return _silhouette(_scene_caster(meshes, occluder), meshes, _camera_at(camera, size_wh or camera.size_wh))


def _scene_caster(meshes: list[TriMesh], occluder: TriMesh | None):
    from hmdo_geom.mesh.rays import RayCaster

    return RayCaster(meshes + ([occluder] if occluder is not None else []))


#: Camera-frame pixel rays by (size, K, dist), 12 bytes a pixel (see camera_rays).
_RAY_CACHE: dict[tuple, np.ndarray] = {}
_RAY_CACHE_MAX = 24


def camera_rays(cam: Camera) -> np.ndarray:
    """(H·W, 3) float32 camera-frame rays through the pixel centres (row-major), z = 1, distortion undone.

    Cached by intrinsics (size, K, dist) for the process: undistorting every pixel of a 512×384 view
    costs ~0.5 s, a world-frame rotation of the cached rays milliseconds (``d_world = Rᵀ d``).
    Read-only: do not modify the returned array.
    """
    key = (tuple(cam.size_wh), cam.K.tobytes(), cam.dist.tobytes())
    rays = _RAY_CACHE.get(key)
    if rays is None:
        bare = Camera(name=cam.name, size_wh=cam.size_wh, K=cam.K, dist=cam.dist)  # R = I, t = 0
        rays = bare.pixel_rays(normalize=False)[1].astype(np.float32)
        rays.setflags(write=False)
        if len(_RAY_CACHE) >= _RAY_CACHE_MAX:
            _RAY_CACHE.pop(next(iter(_RAY_CACHE)))
        _RAY_CACHE[key] = rays
    return rays


def projection_roi(meshes: list[TriMesh], cam: Camera, margin: float = 2.0) -> tuple[slice, slice] | None:
    """Rows and columns holding the projection of every vertex (± ``margin`` px); None: use the whole image.

    Only when every vertex projects inside the image: beyond its border a distortion polynomial may fold
    back, and the vertices' bounding box would no longer hold their triangles' images.

    Parameters
    ----------
    meshes : list of TriMesh, metres, world frame
    cam : Camera
    margin : float, pixels added on every side

    Returns
    -------
    (rows, cols) : two slices into an ``(H, W)`` image, or None
    """
    pts = np.concatenate([m.vertices for m in meshes])
    uv, z = cam.project(pts)
    if np.any(z <= 1e-6) or not np.all(np.isfinite(uv)) or not np.all(cam.in_image(uv)):
        return None
    w, h = cam.size_wh
    c0, r0 = np.floor(uv.min(axis=0) - margin).astype(int)
    c1, r1 = np.ceil(uv.max(axis=0) + margin).astype(int)
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1 + 1, w), min(r1 + 1, h)
    return (slice(r0, max(r0, r1)), slice(c0, max(c0, c1)))


def _silhouette(caster, meshes: list[TriMesh], cam: Camera) -> np.ndarray:
    """(H, W) bool: pixels whose first hit is one of ``meshes`` (the first bodies of ``caster``).

    Only the pixels around the projected vertices are cast (a triangle's image hugs its corners' up to
    the lens distortion's bend across one triangle, far below the 2-pixel margin).
    """
    w, h = cam.size_wh
    out = np.zeros((h, w), dtype=bool)
    roi = projection_roi(meshes, cam)
    rows, cols = roi if roi is not None else (slice(0, h), slice(0, w))
    if rows.stop <= rows.start or cols.stop <= cols.start:
        return out
    d = camera_rays(cam).reshape(h, w, 3)[rows, cols].reshape(-1, 3)
    R = cam.R.astype(np.float32)
    dirs = d[:, :1] * R[0] + d[:, 1:2] * R[1] + d[:, 2:] * R[2]  # rows (Rᵀ d)ᵀ; faster than a (N,3)@(3,3)
    hits = caster.cast(cam.center[None], dirs)
    out[rows, cols] = (hits.hit & (hits.geometry_id < len(meshes))).reshape(rows.stop - rows.start,
                                                                             cols.stop - cols.start)
    return out


def mask_iou(mesh_or_meshes: TriMesh | Sequence[TriMesh], cameras: Sequence[Camera], masks: np.ndarray, *,
             occluder: TriMesh | None = None) -> np.ndarray:
    """Intersection over union of the rendered visible silhouette with a mask, per view.

    Parameters
    ----------
    mesh_or_meshes : TriMesh or sequence of TriMesh, metres, world frame
        The object in one frame (several meshes form one object).
    cameras : sequence of V Camera
        Rescaled to the masks' resolution when their ``size_wh`` differs (same aspect ratio).
    masks : (V, H, W) bool (or 0/255 uint8)
        Observed (or true) visible object masks, one per camera.
    occluder : TriMesh, optional
        The hand, hiding the object where it is in front (the masks then are hand-occluded too).

    Returns
    -------
    iou : (V,) float64 in [0, 1]
        NaN for a view where both the rendering and the mask are empty (use ``np.nanmean``).

    Notes
    -----
    One BVH serves every view; per view only the pixels around the object's projected vertices are
    cast, through rays cached per camera intrinsics (:func:`camera_rays`): ~0.03 s a 512×384 view once
    warm (the first call per camera pays the undistortion of every pixel, ~0.5 s).
    """
    m = np.asarray(masks)
    cams = list(cameras)
    if m.ndim != 3 or m.shape[0] != len(cams):
        raise ValueError(f"masks: expected shape ({len(cams)}, H, W) (one per camera), got {m.shape}")
    m = m > 0 if m.dtype != bool else m
    H, W = m.shape[1:]
    meshes = _as_meshes(mesh_or_meshes, "mesh_or_meshes")
    caster = _scene_caster(meshes, occluder)  # one BVH for every view
    iou = np.empty(len(cams))
    for k, cam in enumerate(cams):
        r = _silhouette(caster, meshes, _camera_at(cam, (W, H)))
        union = np.count_nonzero(r | m[k])
        iou[k] = np.count_nonzero(r & m[k]) / union if union else np.nan
    return iou


def _box_intersection(a: TriMesh, b: TriMesh) -> np.ndarray | None:
    ba, bb = a.bounds(), b.bounds()
    lo = np.maximum(ba[0], bb[0])
    hi = np.minimum(ba[1], bb[1])
    return None if np.any(hi <= lo) else np.stack([lo, hi])


class _Body:
    """Occupancy and unsigned distance queries against one closed mesh (one Embree scene)."""

    def __init__(self, mesh: TriMesh) -> None:
        from hmdo_geom.mesh.rays import build_scene

        self._scene = build_scene([mesh])

    def query(self, points: np.ndarray, *, distance: bool) -> tuple[np.ndarray, np.ndarray | None]:
        import open3d as o3d

        q = o3d.core.Tensor.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
        inside = self._scene.compute_occupancy(q, nsamples=3).numpy() > 0.5
        dist = self._scene.compute_distance(q).numpy() if distance else None
        return inside, dist


def intersection_volume_cm3(object: TriMesh, hand: TriMesh, *, voxel_mm: float = 1.0,  # noqa: A002
                            block: int = 8, chunk: int = 1 << 20, grid_offset=(0.0, 0.0, 0.0)) -> float:
    """Volume inside both meshes, by voxelisation (Hasson et al. 2019), in cm³.

    Parameters
    ----------
    object, hand : TriMesh, closed, metres, same frame
    voxel_mm : float
        Edge of the cubic voxels, millimetres. The grid covers the intersection of the two bounding
        boxes, voxel centres at ``lo + (i + ½) · voxel``; a voxel counts when its centre is inside both
        meshes. Measured on two spheres' lens (tests): within 0.7 % at 1 mm, 1.3 % at 2 mm.
    block : int
        Voxels are classified ``block³`` at a time first: a block whose bounding sphere lies wholly
        inside (or outside) a mesh, by the distance of its centre to that surface, is counted (or
        dropped) without testing its voxels, so only blocks near a surface are voxelised finely. The
        result is that of testing every voxel (up to float32 rounding at the surfaces); 1 disables it.
    chunk : int
        Points per query batch (bounds memory).
    grid_offset : (3,) float in [0, 1), voxels
        Shift of the grid origin (the grid starts ``offset · voxel`` below the box); the spread of the
        volume over a few offsets is its discretisation noise (``benchmarks/deformation.py``).

    Returns
    -------
    volume : float, cm³ (0.0 when the bounding boxes do not overlap)
    """
    if not (np.isfinite(voxel_mm) and voxel_mm > 0):
        raise ValueError(f"voxel_mm: expected a positive edge length in mm, got {voxel_mm}")
    if int(block) < 1:
        raise ValueError(f"block: expected a positive number of voxels, got {block}")
    box = _box_intersection(object, hand)
    if box is None:
        return 0.0
    s = voxel_mm / 1000.0
    off = np.asarray(grid_offset, dtype=np.float64).reshape(-1)
    if off.shape != (3,) or not np.all((off >= 0) & (off < 1)):
        raise ValueError(f"grid_offset: expected 3 fractions of a voxel in [0, 1), got {grid_offset}")
    box = np.stack([box[0] - off * s, box[1]])
    k = int(block)
    counts = np.maximum(np.ceil((box[1] - box[0]) / s).astype(np.int64), 1)
    nb = -(-counts // k)  # blocks per axis
    bodies = [_Body(hand), _Body(object)]  # the hand first: usually the smaller region
    radius = 0.5 * np.sqrt(3.0) * k * s  # bounding sphere of a block
    total = 0
    bidx = np.stack(np.meshgrid(*[np.arange(n) for n in nb], indexing="ij"), axis=-1).reshape(-1, 3)
    offs = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    for lo in range(0, len(bidx), max(1, chunk // 8)):
        b = bidx[lo:lo + max(1, chunk // 8)]
        # clipped block extents (voxel index ranges) and the full/partial flags
        first = b * k
        size = np.minimum(first + k, counts) - first
        centre = box[0] + (first + 0.5 * size) * s
        full = np.ones(len(b), dtype=bool)  # wholly inside every body so far
        alive = np.ones(len(b), dtype=bool)
        for body in bodies:
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            if k == 1:
                inside, _ = body.query(centre[idx], distance=False)
                alive[idx] = inside
                continue
            inside, dist = body.query(centre[idx], distance=True)
            clear = dist > radius
            alive[idx[~inside & clear]] = False
            full[idx[~(inside & clear)]] = False
        full &= alive
        total += int(size[full].prod(axis=1).sum())
        mixed = np.flatnonzero(alive & ~full)
        for m0 in range(0, len(mixed), max(1, chunk // len(offs))):
            mb = mixed[m0:m0 + max(1, chunk // len(offs))]
            vox = first[mb][:, None, :] + offs[None, :, :]
            valid = np.all(vox < (first[mb] + size[mb])[:, None, :], axis=2).ravel()
            pts = (box[0] + (vox.reshape(-1, 3)[valid] + 0.5) * s)
            keep = np.ones(len(pts), dtype=bool)
            for body in bodies:
                idx = np.flatnonzero(keep)
                if idx.size == 0:
                    break
                keep[idx] = body.query(pts[idx], distance=False)[0]
            total += int(np.count_nonzero(keep))
    logger.debug("intersection volume: %d of %d voxels of %.2f mm", total, int(np.prod(counts)), voxel_mm)
    return total * voxel_mm**3 / 1000.0


def _depths_inside(points: np.ndarray, body: TriMesh) -> np.ndarray:
    """(K,) metres: distance to ``body``'s surface of the points inside it (one Embree scene; only the
    points within the body's bounding box are tested)."""
    lo, hi = body.vertices.min(axis=0), body.vertices.max(axis=0)  # (TriMesh.bounds also checks the faces)
    cand = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
    if cand.size == 0:
        return np.zeros(0)
    b = _Body(body)
    inside, _ = b.query(points[cand], distance=False)
    if not inside.any():
        return np.zeros(0)
    return b.query(points[cand[inside]], distance=True)[1].astype(np.float64)


def penetration_depth_mm(object: TriMesh, hand: TriMesh, *, symmetric: bool = True) -> float:  # noqa: A002
    """Deepest penetration between the hand and the object, millimetres.

    The depth of a vertex inside the other mesh is its distance to that mesh's surface. With
    ``symmetric`` (default) the result is the larger of the deepest object vertex inside the hand
    and the deepest hand vertex inside the object (a fingertip pushed into a flat face has no object
    vertex inside the hand, but its own vertices are inside the object); otherwise only object
    vertices inside the hand count (what Eq. 10 calls ``d``).

    Parameters
    ----------
    object, hand : TriMesh, closed, metres, same frame

    Returns
    -------
    depth : float, mm (0.0 without penetration)
    """
    d = _depths_inside(object.vertices, hand)
    if symmetric:
        d = np.concatenate([d, _depths_inside(hand.vertices, object)])
    return float(d.max() * 1000.0) if d.size else 0.0


def _check_pair(pred: np.ndarray, truth: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64)
    t = np.asarray(truth, dtype=np.float64)
    if p.shape != t.shape or p.ndim < 2 or p.shape[-1] != 3:
        raise ValueError(f"{what}: expected pred and truth of the same shape (..., 3), got {p.shape} and {t.shape}")
    return p, t


def _stats_mm(err_m: np.ndarray) -> dict:
    e = np.asarray(err_m, dtype=np.float64).ravel() * 1000.0
    if e.size == 0:
        return {"mean": float("nan"), "max": float("nan"), "rms": float("nan"), "median": float("nan"), "n": 0}
    return {"mean": float(e.mean()), "max": float(e.max()), "rms": float(np.sqrt((e**2).mean())),
            "median": float(np.median(e)), "n": int(e.size)}


def vertex_error_mm(pred: np.ndarray, truth: np.ndarray, region: np.ndarray | None = None) -> dict:
    """Per-vertex Euclidean error statistics, millimetres.

    Parameters
    ----------
    pred, truth : (N, 3) float64, metres, same frame and vertex order
    region : (K,) int vertex ids or (N,) bool mask, optional
        Restrict the statistics to these vertices (e.g. the contact region).

    Returns
    -------
    dict with ``mean``, ``max``, ``rms``, ``median`` (mm) and ``n`` (vertices counted; NaN stats when 0)
    """
    p, t = _check_pair(pred, truth, "vertex_error_mm")
    e = np.linalg.norm(p - t, axis=-1)
    if region is not None:
        r = np.asarray(region)
        if r.dtype == bool and r.shape != e.shape:
            raise ValueError(f"region: boolean mask expected shape {e.shape}, got {r.shape}")
        e = e[r]
    return _stats_mm(e)


def displaced_region(rest: np.ndarray, deformed: np.ndarray, *, threshold_mm: float = 1.0) -> np.ndarray:
    """Ids of the vertices a deformation moved by more than ``threshold_mm`` (e.g. the true contact region).

    Parameters
    ----------
    rest, deformed : (N, 3) float64, metres, same frame and vertex order (e.g. the rigidly posed
        template and the true deformed object)

    Returns
    -------
    ids : (K,) int64, sorted
    """
    p, t = _check_pair(deformed, rest, "displaced_region")
    return np.flatnonzero(np.linalg.norm(p - t, axis=-1) * 1000.0 > threshold_mm).astype(np.int64)


def folded_vertices(rest: np.ndarray, deformed: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Ids of the vertices of faces that a deformation turned over (the surface folded onto itself).

    A face is folded when its normal in ``deformed`` points against its normal in ``rest`` (negative dot
    product). Used to tell apart, in a synthetic truth, the vertices no smooth deformation model can
    reach (``benchmarks/deformation.py`` reports the contact error with and without them).

    Parameters
    ----------
    rest, deformed : (N, 3) float64, metres, same frame and vertex order
    faces : (F, 3) int64

    Returns
    -------
    ids : (K,) int64, sorted
    """
    p, t = _check_pair(deformed, rest, "folded_vertices")
    F = np.asarray(faces, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and (F.min() < 0 or F.max() >= len(p))):
        raise ValueError(f"faces: expected (F, 3) vertex ids in [0, {len(p)}), got shape {F.shape}")
    n0 = np.cross(t[F[:, 1]] - t[F[:, 0]], t[F[:, 2]] - t[F[:, 0]])
    n1 = np.cross(p[F[:, 1]] - p[F[:, 0]], p[F[:, 2]] - p[F[:, 0]])
    flipped = np.einsum("ij,ij->i", n0, n1) < 0
    return np.unique(F[flipped].ravel()).astype(np.int64)


def joint_error_mm(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Mean per-joint position error (MPJPE) and friends, millimetres.

    Parameters
    ----------
    pred, truth : (J, 3) or (T, J, 3) float64, metres

    Returns
    -------
    dict with ``mean`` (the MPJPE), ``max``, ``rms``, ``median`` (mm), ``n`` and ``per_joint`` (J,) mm means
    """
    p, t = _check_pair(pred, truth, "joint_error_mm")
    e = np.linalg.norm(p - t, axis=-1)
    out = _stats_mm(e)
    out["per_joint"] = (e.reshape(-1, e.shape[-1]).mean(axis=0) * 1000.0).tolist()
    return out


def jitter_acceleration(x: np.ndarray, fps: float) -> float:
    """Mean acceleration magnitude of a trajectory, mm/s² (a temporal-smoothness measure).

    Parameters
    ----------
    x : (T, N, 3) or (T, 3) float64, metres
        Positions over T ≥ 3 frames (vertices, joints).
    fps : float
        Frame rate, frames per second. The acceleration is the second finite difference
        ``(x[t+1] − 2 x[t] + x[t−1]) · fps²``; divide by ``fps²`` for mm per frame².

    Returns
    -------
    jitter : float, mm/s², mean over frames and points of ``|a|``
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 2:
        a = a[:, None]
    if a.ndim != 3 or a.shape[-1] != 3 or a.shape[0] < 3:
        raise ValueError(f"x: expected shape (T, N, 3) with T >= 3, got {np.shape(x)}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    acc = (a[2:] - 2.0 * a[1:-1] + a[:-2]) * fps**2
    return float(np.linalg.norm(acc, axis=-1).mean() * 1000.0)


def hand_contact_fraction(object: TriMesh, hand: TriMesh, *, threshold_mm: float = 2.0) -> float:  # noqa: A002
    """Fraction of hand vertices in contact with the object in one frame.

    A hand vertex is in contact when it lies inside the object or within ``threshold_mm`` of its surface.

    Returns
    -------
    fraction : float in [0, 1]
    """
    import open3d as o3d

    from hmdo_geom.mesh.rays import RayCaster, build_scene

    q = np.ascontiguousarray(hand.vertices, dtype=np.float32)
    dist = build_scene([object]).compute_distance(o3d.core.Tensor.from_numpy(q)).numpy()
    touching = (dist <= threshold_mm / 1000.0) | RayCaster(object).occupancy(hand.vertices)
    return float(touching.mean()) if len(touching) else 0.0


def contact_ratio(objects: Sequence[TriMesh], hands: Sequence[TriMesh], *, threshold_mm: float = 2.0) -> float:
    """Fraction of frames in which the hand touches the object.

    A frame is in contact when any hand vertex lies inside the object or within ``threshold_mm`` of its
    surface (:func:`hand_contact_fraction` > 0).

    Parameters
    ----------
    objects, hands : sequences of T TriMesh, metres, world frame, frame by frame

    Returns
    -------
    ratio : float in [0, 1] (NaN for T = 0)
    """
    objs, hs = list(objects), list(hands)
    if len(objs) != len(hs):
        raise ValueError(f"objects, hands: expected the same number of frames, got {len(objs)} and {len(hs)}")
    if not objs:
        return float("nan")
    flags = [hand_contact_fraction(o, h, threshold_mm=threshold_mm) > 0 for o, h in zip(objs, hs, strict=True)]
    return float(np.mean(flags))
