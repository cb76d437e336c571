"""Hand-occluded object silhouettes by ray casting, the H_n(M̃_h, M(α)) of Eq. 6, for many poses at once.

One BVH of the template (object frame) serves every candidate pose: a pixel ray ``o + s d`` is moved
into the object frame of a candidate ``world_from_object = (R, t)`` as ``o' = Rᵀ(o − t)``, ``d' = Rᵀ d``
(the ray parameter is unchanged by a rigid motion). The hand is handled once per frame: its z-depth
is cast per pixel, and each pixel direction is scaled by it, so an any-hit query on the object with
``tfar = 1`` answers "the object is hit in front of the hand" (Embree ``test_occlusions``). A whole
population is packed into one (P·N, 6) float32 ray array and answered by one Embree call.

Only a region of interest per view is cast (:func:`mask_roi`), at a chosen resolution ``scale``
relative to the masks; the target masks are area-averaged to that resolution, so a coarse level
compares the binary silhouette with the fraction of each coarse pixel the mask covers ("soft IoU").
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import open3d as o3d

from hmdo_geom.camera import Camera
from hmdo_geom.mesh.rays import build_scene
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

__all__ = ["FrameTarget", "SilhouetteRenderer", "mask_roi", "project_bbox", "iou"]

#: z-depth (metres, pixel directions have camera z = 1) standing for "no hand on this pixel".
FAR_DEPTH = 1000.0
#: side of the tiles (pixels) in which :class:`SilhouetteRenderer` undistorts its pixel rays on demand
RAY_TILE_PX = 32
Box = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), pixels


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def mask_roi(mask: np.ndarray, *, margin: float = 0.25, min_margin_px: int = 4,
             extra: Box | None = None) -> Box | None:
    """Region of interest of one view: the mask's bounding box grown by ``margin`` of its size.

    Parameters
    ----------
    mask : (H, W) bool
    margin : float, fraction of the box's larger side added on every side
    min_margin_px : int, at least this many pixels added on every side
    extra : box (x0, y0, x1, y1), optional, united with the result (e.g. the previous projection)

    Returns
    -------
    (x0, y0, x1, y1) int box clipped to the image, or None when the mask is empty and no extra box is given.
    """
    h, w = mask.shape
    bx, by, bw, bh = cv2.boundingRect(np.ascontiguousarray(mask, dtype=np.uint8))  # 10x faster than np.nonzero
    boxes = []
    if bw > 0 and bh > 0:
        x0, x1, y0, y1 = bx, bx + bw, by, by + bh
        m = max(min_margin_px, int(np.ceil(margin * max(x1 - x0, y1 - y0))))
        boxes.append((x0 - m, y0 - m, x1 + m, y1 + m))
    if extra is not None:
        boxes.append(extra)
    if not boxes:
        return None
    b = np.array(boxes)
    x0, y0 = max(0, int(b[:, 0].min())), max(0, int(b[:, 1].min()))
    x1, y1 = min(w, int(b[:, 2].max())), min(h, int(b[:, 3].max()))
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


def _hull_points(points: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull of ``points`` (N, 3) (all of them when degenerate): the same pixel box."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return points[ConvexHull(points).vertices]
    except (QhullError, ValueError):  # flat or degenerate: all points
        return points


def project_bbox(camera: Camera, points: np.ndarray, *, margin_px: int = 4) -> Box | None:
    """Pixel bounding box of world ``points`` (N, 3) seen by ``camera`` (points behind it ignored)."""
    uv, z = camera.project(points)
    uv = uv[z > 1e-6]
    if not len(uv):
        return None
    w, h = camera.size_wh
    x0, y0 = np.floor(uv.min(0)).astype(int) - margin_px
    x1, y1 = np.ceil(uv.max(0)).astype(int) + 1 + margin_px
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    return (int(x0), int(y0), int(x1), int(y1)) if x1 > x0 and y1 > y0 else None


def boundary_band(cover: np.ndarray, radius_px: int) -> np.ndarray:
    """(H, W) bool: pixels within ``radius_px`` of the boundary of the silhouette ``cover`` (H, W) bool."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    m = cover.astype(np.uint8)
    edges = cv2.dilate(m, kernel).astype(bool) & ~cv2.erode(m, kernel).astype(bool)
    big = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return cv2.dilate(edges.astype(np.uint8), big).astype(bool)


def restrict_to_boundary(frame: FrameTarget, hits: np.ndarray, radius_px: int) -> FrameTarget:
    """The rays of ``frame`` within ``radius_px`` of a silhouette's boundary; the others' cover held fixed.

    A pose within a few pixels' motion of the one whose silhouette is ``hits`` changes the cover of boundary
    pixels only: the rays left out keep their cover (``hits``), summed once into ``fixed_inter``/``fixed_area``,
    so :meth:`SilhouetteRenderer.iou` gives the same value for such poses at a fraction of the rays.

    Parameters
    ----------
    frame : FrameTarget (not itself restricted)
    hits : (N,) bool, each ray's cover under the pose the band is drawn around
    radius_px : int, pixels at the frame's resolution
    """
    N, V = frame.n_rays, len(frame.starts)
    bounds = np.r_[frame.starts, N]
    keep = np.zeros(N, bool)
    fixed_inter, fixed_area = np.zeros(V), np.zeros(V)
    for j in range(V):
        a, b = bounds[j], bounds[j + 1]
        px = frame.pixels[a:b]
        w, h = frame.sizes_wh[frame.views[j]]
        cover = np.zeros((h, w), bool)
        cover[px[:, 1], px[:, 0]] = hits[a:b]
        k = boundary_band(cover, radius_px)[px[:, 1], px[:, 0]]
        if not k.any():
            k[0] = True  # a view block is never empty (reduceat over an empty block reads its neighbour)
        keep[a:b] = k
        out = ~k
        fixed_inter[j] = float(frame.target[a:b][out & hits[a:b]].sum(dtype=np.float64))
        fixed_area[j] = float(np.count_nonzero(out & hits[a:b]))
    counts = np.add.reduceat(keep.astype(np.int64), frame.starts) if V else np.zeros(0, np.int64)
    starts = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64) if V else frame.starts
    return FrameTarget(scale=frame.scale, origins=frame.origins[keep], directions=frame.directions[keep],
                       target=frame.target[keep], starts=starts, views=frame.views, target_area=frame.target_area,
                       rois=frame.rois, sizes_wh=frame.sizes_wh, pixels=frame.pixels[keep],
                       fixed_inter=fixed_inter, fixed_area=fixed_area)


@dataclass(kw_only=True, eq=False)
class FrameTarget:
    """One frame's target masks and hand-scaled pixel rays at one resolution, every view concatenated.

    Attributes
    ----------
    scale : float, resolution relative to the masks given to :meth:`SilhouetteRenderer.prepare`
    origins : (N, 3) float32, world, metres (camera centre of each ray)
    directions : (N, 3) float32, world; camera-frame z = hand depth (metres) or :data:`FAR_DEPTH`
    target : (N,) float32 in [0, 1], mask coverage of each ray's pixel
    starts : (V,) int64, first ray of each view (views with no rays are absent from ``views``)
    views : (V,) int64, index of each ray block's view in the camera list
    target_area : (V,) float64, the mask's whole area at this resolution (pixels), inside the ROI or not
    rois : list of box per camera (at this resolution) or None
    sizes_wh : list of (w, h) per camera at this resolution
    pixels : (N, 2) int32, (x, y) of each ray's pixel at this resolution
    fixed_inter, fixed_area : (V,) float64, the target covered and the pixels covered by rays left out of a
        frame restricted to a silhouette's boundary (:func:`restrict_to_boundary`), whose cover is held fixed;
        zeros for a full frame
    """

    scale: float
    origins: np.ndarray
    directions: np.ndarray
    target: np.ndarray
    starts: np.ndarray
    views: np.ndarray
    target_area: np.ndarray
    rois: list[Box | None]
    sizes_wh: list[tuple[int, int]]
    pixels: np.ndarray | None = None
    fixed_inter: np.ndarray | None = None
    fixed_area: np.ndarray | None = None
    _weights: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        V = len(self.starts)
        if self.fixed_inter is None:
            self.fixed_inter = np.zeros(V)
        if self.fixed_area is None:
            self.fixed_area = np.zeros(V)

    @property
    def n_rays(self) -> int:
        return len(self.target)

    def view_weights(self) -> np.ndarray:
        """(N, 2V) float32: column j holds ``target`` on view block j's rays, column V + j ones there (cached)."""
        w = self._weights
        if w is None:
            V, N = len(self.starts), self.n_rays
            block = np.repeat(np.arange(V), np.diff(np.r_[self.starts, N]))
            w = np.zeros((N, 2 * V), np.float32)
            w[np.arange(N), block] = self.target
            w[np.arange(N), V + block] = 1.0
            self._weights = w
        return w


class SilhouetteRenderer:
    """Ray-cast silhouettes of one rigid template (one BVH, built once) under many poses.

    Parameters
    ----------
    template : TriMesh, object frame, metres
    nthreads : int, Embree threads (0: all)
    max_rays_per_call : int, rays per Embree call (bounds memory: 24 bytes a ray; the ray buffer is kept
        and reused between calls, so a moderate size avoids re-faulting tens of MB per population)

    Not thread-safe (one ray buffer per renderer): use one renderer per thread.
    """

    def __init__(self, template: TriMesh, *, nthreads: int = 0, max_rays_per_call: int = 1_000_000) -> None:
        if not isinstance(template, TriMesh) or template.n_faces == 0:
            raise ValueError("template: expected a TriMesh with faces")
        self.template = template
        self._scene = build_scene([template], nthreads=nthreads)
        self._nthreads = int(nthreads)
        self._hand_cache: tuple[TriMesh, o3d.t.geometry.RaycastingScene, np.ndarray] | None = None
        self.max_rays_per_call = int(max_rays_per_call)
        self._grids: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # centre, rays, tiles done
        #: Candidate poses evaluated so far (each pose counts once, whatever the number of views).
        self.n_evaluations = 0
        self._hull: np.ndarray | None = None
        self._buffer = np.empty(0, np.float32)

    @property
    def hull_vertices(self) -> np.ndarray:
        """(K, 3) float64 vertices of the template's convex hull, object frame (computed once).

        A pinhole projection's pixel box of the template is the box of these points' projections (a
        linear-fractional map takes its extremes over a polytope at vertices; with lens distortion nearly so,
        which the ROIs' pixel margins cover), so ROIs project K ≪ N points.
        """
        if self._hull is None:
            self._hull = _hull_points(self.template.vertices)
        return self._hull

    def _hand_scene(self, hand: TriMesh) -> tuple[o3d.t.geometry.RaycastingScene, np.ndarray]:
        """The hand's BVH and its convex hull's vertices (K, 3) (world), built once per hand mesh."""
        # keyed by the mesh object itself (not id(): a freed mesh's id is reused by the next frame's hand)
        if self._hand_cache is None or self._hand_cache[0] is not hand:
            self._hand_cache = (hand, build_scene([hand], nthreads=self._nthreads), _hull_points(hand.vertices))
        return self._hand_cache[1], self._hand_cache[2]

    def _ray_grid(self, cam: Camera, box: Box) -> tuple[np.ndarray, np.ndarray]:
        """(3,) float32 centre and (H, W, 3) float32 z-unit directions of the pixels, valid inside ``box``.

        The directions are undistorted tile by tile (:data:`RAY_TILE_PX` pixels a side), each tile once per
        camera, when a box first needs it: a search at several resolutions pays only for the pixels its
        regions of interest cover (its first frame undistorted every pixel of every level before).
        """
        key = (cam.name, cam.size_wh, cam.K.tobytes(), cam.dist.tobytes(), cam.R.tobytes(), cam.t.tobytes())
        entry = self._grids.get(key)
        w, h = cam.size_wh
        T = RAY_TILE_PX
        if entry is None:
            if len(self._grids) > 64:
                self._grids.clear()
            entry = (cam.center.astype(np.float32), np.zeros((h, w, 3), np.float32),
                     np.zeros((-(-h // T), -(-w // T)), bool))
            self._grids[key] = entry
        centre, grid, done = entry
        x0, y0, x1, y1 = box
        todo = np.argwhere(~done[y0 // T:-(-y1 // T), x0 // T:-(-x1 // T)]) + (y0 // T, x0 // T)
        if len(todo):
            slots = [(ty * T, min(h, ty * T + T), tx * T, min(w, tx * T + T)) for ty, tx in todo]
            uv = np.concatenate([np.stack(np.meshgrid(np.arange(xa, xb, dtype=np.float64),
                                                      np.arange(ya, yb, dtype=np.float64)), axis=-1).reshape(-1, 2)
                                 for ya, yb, xa, xb in slots])
            d = cam.pixel_rays(uv, normalize=False)[1].astype(np.float32)  # one undistortion for all new tiles
            k = 0
            for ya, yb, xa, xb in slots:
                n = (yb - ya) * (xb - xa)
                grid[ya:yb, xa:xb] = d[k:k + n].reshape(yb - ya, xb - xa, 3)
                k += n
            done[todo[:, 0], todo[:, 1]] = True
        return centre, grid

    def prepare(self, cameras: Sequence[Camera], masks: np.ndarray | None, *, scale: float = 1.0,
                rois: Sequence[Box | None] | None = None, hand_mesh: TriMesh | None = None,
                occluded: np.ndarray | None = None) -> FrameTarget:
        """Pixel rays of every view's ROI at ``scale``, hand depth folded into their length.

        Parameters
        ----------
        cameras : V cameras at the masks' resolution
        masks : (V, H, W) bool target masks, or None (rendering only: targets are zero)
        scale : float in (0, 1], resolution of the rays relative to the masks
        rois : per view box (x0, y0, x1, y1) at the masks' resolution, None for a view to skip;
            default the whole image
        hand_mesh : TriMesh, world frame, optional; its pixels hide the object behind it
        occluded : (V, H, W) bool at the masks' resolution, optional: pixels where something not modelled is seen
            in front (the segmenter's skin outside the object's mask: the forearm and any part of the hand the
            tracked mesh misses); the object is hidden there whatever its depth
        """
        V = len(cameras)
        if masks is not None and (masks.ndim != 3 or masks.shape[0] != V):
            raise ValueError(f"masks: expected shape ({V}, H, W), got {masks.shape}")
        if occluded is not None and (occluded.ndim != 3 or occluded.shape[0] != V):
            raise ValueError(f"occluded: expected shape ({V}, H, W), got {occluded.shape}")
        if rois is None:
            rois = [(0, 0, c.size_wh[0], c.size_wh[1]) for c in cameras]
        o_parts, d_parts, t_parts, starts, views, areas, level_rois, sizes = [], [], [], [], [], [], [], []
        p_parts = []
        n = 0
        for i, cam in enumerate(cameras):
            c = cam.scaled(scale) if scale != 1.0 else cam
            w, h = c.size_wh
            sizes.append((w, h))
            if masks is not None:
                m = masks[i]
                if m.shape != (cam.size_wh[1], cam.size_wh[0]):
                    raise ValueError(f"masks[{i}] ({cam.name}): expected shape {(cam.size_wh[1], cam.size_wh[0])}, "
                                     f"got {m.shape}")
                soft = m.astype(np.float32)
                if (w, h) != cam.size_wh:
                    soft = cv2.resize(soft, (w, h), interpolation=cv2.INTER_AREA)
            else:
                soft = np.zeros((h, w), np.float32)
            box = rois[i]
            if box is None:
                level_rois.append(None)
                continue
            x0, y0, x1, y1 = (int(np.floor(box[0] * scale)), int(np.floor(box[1] * scale)),
                              int(np.ceil(box[2] * scale)), int(np.ceil(box[3] * scale)))
            x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
            if x1 <= x0 or y1 <= y0:
                level_rois.append(None)
                continue
            level_rois.append((x0, y0, x1, y1))
            centre, grid = self._ray_grid(c, (x0, y0, x1, y1))
            dirs = grid[y0:y1, x0:x1].reshape(-1, 3)
            origins = np.broadcast_to(centre, dirs.shape)
            depth = np.full((y1 - y0, x1 - x0), FAR_DEPTH, dtype=np.float32)
            if hand_mesh is not None:
                # only the pixels of the hand's projected box can see it: cast those alone (exact; every pixel
                # when part of the hand is not in front of the camera, whose projection is then unbounded)
                scene, hull = self._hand_scene(hand_mesh)
                in_front = bool(np.all(hull @ c.R[2] + c.t[2] > 1e-6))
                hb = project_bbox(c, hull, margin_px=2) if in_front else (x0, y0, x1, y1)
                if hb is not None:
                    hx0, hy0, hx1, hy1 = max(x0, hb[0]), max(y0, hb[1]), min(x1, hb[2]), min(y1, hb[3])
                    if hx1 > hx0 and hy1 > hy0:
                        hd = grid[hy0:hy1, hx0:hx1].reshape(-1, 3)
                        rays = np.empty((len(hd), 6), np.float32)
                        rays[:, :3] = centre
                        rays[:, 3:] = hd
                        t_hand = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
                        depth[hy0 - y0:hy1 - y0, hx0 - x0:hx1 - x0] = np.where(
                            np.isfinite(t_hand), t_hand, FAR_DEPTH).reshape(hy1 - hy0, hx1 - hx0)
            if occluded is not None and occluded[i].any():
                occ = occluded[i].astype(np.float32)
                if (w, h) != cam.size_wh:
                    occ = cv2.resize(occ, (w, h), interpolation=cv2.INTER_AREA)
                depth[occ[y0:y1, x0:x1] >= 0.5] = 0.0  # a zero-length ray never reaches the object
            target = soft[y0:y1, x0:x1].ravel()
            area = float(soft.sum(dtype=np.float64))
            yy, xx = np.mgrid[y0:y1, x0:x1]
            pix = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.int32)
            depth = depth.ravel()
            p_parts.append(pix)
            o_parts.append(np.array(origins, dtype=np.float32))
            d_parts.append(dirs * depth[:, None])
            t_parts.append(target)
            starts.append(n)
            views.append(i)
            areas.append(area)
            n += len(dirs)

        def cat(parts: list[np.ndarray], k: int) -> np.ndarray:
            return np.concatenate(parts) if parts else np.zeros((0, k), np.float32)

        return FrameTarget(scale=scale, origins=cat(o_parts, 3), directions=cat(d_parts, 3),
                           target=np.concatenate(t_parts) if t_parts else np.zeros(0, np.float32),
                           starts=np.asarray(starts, np.int64), views=np.asarray(views, np.int64),
                           target_area=np.asarray(areas, np.float64), rois=level_rois, sizes_wh=sizes,
                           pixels=np.concatenate(p_parts) if p_parts else np.zeros((0, 2), np.int32))

    def visible(self, frame: FrameTarget, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Whether each ray sees the object (in front of the hand) under each pose.

        Parameters
        ----------
        frame : FrameTarget
        R : (P, 3, 3) float, world_from_object rotations; t : (P, 3) float, metres

        Returns
        -------
        hits : (P, N) bool
        """
        R = np.asarray(R, dtype=np.float32).reshape(-1, 3, 3)
        t = np.asarray(t, dtype=np.float32).reshape(-1, 3)
        P, N = len(R), frame.n_rays
        self.n_evaluations += P
        out = np.zeros((P, N), dtype=bool)
        if N == 0:
            return out
        per = max(1, self.max_rays_per_call // N)
        size = min(per, P) * N * 6
        if self._buffer.size < size:
            self._buffer = np.empty(size, np.float32)
        rays = self._buffer[:size].reshape(min(per, P), N, 6)
        bounds = np.r_[frame.starts, N]
        centres = frame.origins[frame.starts]  # (V, 3): every ray of a view block starts at its camera centre
        # rows: (Rᵀ x)ᵀ = xᵀ R, batched over candidates; the origins once per (candidate, view), not per ray
        moved = np.matmul(centres[None] - t[:, None, :], R)  # (P, V, 3)
        for a in range(0, P, per):
            b = min(P, a + per)
            k = b - a
            buf = rays[:k]
            for j in range(len(centres)):
                buf[:, bounds[j]:bounds[j + 1], :3] = moved[a:b, j, None, :]
            np.matmul(frame.directions[None], R[a:b], out=buf[..., 3:])
            res = self._scene.test_occlusions(o3d.core.Tensor.from_numpy(buf.reshape(k * N, 6)),
                                              tnear=0.0, tfar=1.0, nthreads=self._nthreads)
            out[a:b] = res.numpy().reshape(k, N)
        return out

    def iou(self, frame: FrameTarget, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Soft IoU of each pose's silhouette with the target, per view.

        Returns
        -------
        iou : (P, V) float64, columns in ``frame.views`` order; pixels outside a view's ROI count as
            not covered by the silhouette (the ROI is meant to hold every plausible pose's silhouette).
        """
        hits = self.visible(frame, R, t)
        P = hits.shape[0]
        if frame.n_rays == 0:
            return np.zeros((P, 0))
        hf = hits.astype(np.float32)
        if P <= 4:  # a pose or a few (refinement, measurement): no (N, 2V) weight matrix for a one-off frame
            inter = np.add.reduceat(hf * frame.target[None], frame.starts, axis=1).astype(np.float64)
            area = np.add.reduceat(hf, frame.starts, axis=1).astype(np.float64)
        else:  # a population: per-view sums of target and of ones over the hit rays as one (P, N) x (N, 2V) product
            inter, area = np.split((hf @ frame.view_weights()).astype(np.float64), 2, axis=1)
        inter = inter + frame.fixed_inter[None]
        area = area + frame.fixed_area[None]
        union = area + frame.target_area[None] - inter
        return np.where(union > 0, inter / np.maximum(union, 1e-12), 1.0)

    def render_pose(self, cameras: Sequence[Camera], R: np.ndarray, t: np.ndarray, *,
                    hand_mesh: TriMesh | None = None, margin_px: int = 2) -> list[np.ndarray]:
        """Full-size boolean silhouettes (H, W) of one pose ``world_from_object = (R, t)`` per camera.

        The same silhouettes as :meth:`render` on a whole-image :meth:`prepare` at scale 1, for a fraction of
        the rays: a pixel ray outside the posed template's projected box cannot hit it, so only that box
        (:func:`project_bbox` of the convex hull, ``margin_px`` pixels wider) is cast, as
        :func:`~hmdo_geom.objpose.estimate.pose_ious` does. A camera the template projects outside of gets
        an all-False mask. Not counted in :attr:`n_evaluations` (a rendering, not a search evaluation).
        """
        R = np.asarray(R, dtype=np.float64).reshape(3, 3)
        t = np.asarray(t, dtype=np.float64).reshape(3)
        pts = self.hull_vertices @ R.T + t
        rois = [project_bbox(c, pts, margin_px=margin_px) for c in cameras]
        n0 = self.n_evaluations
        sils = self.render(self.prepare(cameras, None, scale=1.0, rois=rois, hand_mesh=hand_mesh), R, t)
        self.n_evaluations = n0
        return [s if s is not None else np.zeros((c.size_wh[1], c.size_wh[0]), dtype=bool)
                for s, c in zip(sils, cameras, strict=True)]

    def render(self, frame: FrameTarget, R: np.ndarray, t: np.ndarray) -> list[np.ndarray | None]:
        """Full-size boolean silhouettes of one pose, per camera (None for a camera with no ROI)."""
        hits = self.visible(frame, np.asarray(R)[None], np.asarray(t)[None])[0]
        out: list[np.ndarray | None] = [None] * len(frame.sizes_wh)
        bounds = list(frame.starts) + [frame.n_rays]
        for j, i in enumerate(frame.views):
            w, h = frame.sizes_wh[i]
            x0, y0, x1, y1 = frame.rois[i]
            m = np.zeros((h, w), dtype=bool)
            m[y0:y1, x0:x1] = hits[bounds[j]:bounds[j + 1]].reshape(y1 - y0, x1 - x0)
            out[i] = m
        return out
