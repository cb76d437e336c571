"""Visual hulls from calibrated silhouettes (voxel carving + marching cubes), and the Middlebury
multi-view reader used to test the pose search on real silhouettes.

The carving field at a grid point is the smallest, over views, of the bilinearly sampled (blurred)
silhouette value at its projection (points projecting outside an image get 0); the hull is its
0.5 iso-surface (``igl.marching_cubes``), so the surface passes between carved and kept voxels with
sub-voxel accuracy.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.fileio import read_image
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

__all__ = ["read_middlebury", "threshold_silhouettes", "visual_hull", "box_corners"]


def read_middlebury(folder: str | Path, *, par_name: str | None = None) -> tuple[list[Camera], list[np.ndarray]]:
    """Cameras and RGB images of a Middlebury multi-view data set (``*_par.txt``: ``name K R t`` per line).

    Returns
    -------
    cameras : list of Camera (cam_from_world, metres as given, no distortion), images : list of (H, W, 3) uint8
    """
    folder = Path(folder)
    pars = [folder / par_name] if par_name else sorted(folder.glob("*_par.txt"))
    if not pars or not pars[0].is_file():
        raise FileNotFoundError(f"{folder}: no *_par.txt camera parameter file")
    lines = pars[0].read_text().split("\n")
    cams, images = [], []
    for line in lines[1:]:
        parts = line.split()
        if len(parts) != 22:
            continue
        name, vals = parts[0], np.array([float(x) for x in parts[1:]])
        img = read_image(folder / name)
        cams.append(Camera(name=Path(name).stem, size_wh=(img.shape[1], img.shape[0]), K=vals[:9].reshape(3, 3),
                           R=vals[9:18].reshape(3, 3), t=vals[18:21]))
        images.append(img)
    if not cams:
        raise ValueError(f"{pars[0]}: no 'name k11..k33 r11..r33 t1 t2 t3' lines")
    return cams, images


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the axis-aligned box [lo, hi]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return np.where(idx == 0, lo, hi)


def threshold_silhouettes(images: list[np.ndarray], cameras: list[Camera], *, threshold: int = 40,
                          box: tuple[np.ndarray, np.ndarray] | None = None, kernel_px: int = 5) -> np.ndarray:
    """Silhouettes of a bright object on a dark background: max channel > ``threshold``, cleaned.

    Morphological opening then closing (``kernel_px``), restricted to the convex hull of the projected
    ``box`` (the object's known workspace, e.g. the data set's bounding box) when given, and reduced
    to the largest connected component.

    Returns
    -------
    masks : (V, H, W) bool
    """
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_px, kernel_px))
    out = []
    for img, cam in zip(images, cameras, strict=True):
        m = (img.max(axis=2) > threshold).astype(np.uint8)
        m = cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k)
        if box is not None:
            uv, _ = cam.project(box_corners(*box))
            hull = cv2.convexHull(np.round(uv).astype(np.int32))
            region = np.zeros_like(m)
            cv2.fillConvexPoly(region, hull, 1)
            m &= region
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n > 1:
            m = (lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
        out.append(m.astype(bool))
    return np.stack(out)


def _bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N,) bilinear samples of a (H, W) image at pixel positions uv (N, 2); 0 outside."""
    h, w = image.shape
    x, y = uv[:, 0], uv[:, 1]
    inside = (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    out = np.zeros(len(uv))
    x, y = x[inside], y[inside]
    x0 = np.minimum(np.floor(x).astype(int), w - 2)
    y0 = np.minimum(np.floor(y).astype(int), h - 2)
    fx, fy = x - x0, y - y0
    img = image.astype(np.float64)
    out[inside] = ((1 - fx) * (1 - fy) * img[y0, x0] + fx * (1 - fy) * img[y0, x0 + 1]
                   + (1 - fx) * fy * img[y0 + 1, x0] + fx * fy * img[y0 + 1, x0 + 1])
    return out


def visual_hull(cameras: list[Camera], masks: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
                resolution: int = 96, margin: float = 0.05, blur_px: float = 1.0) -> TriMesh:
    """Visual hull of ``masks`` inside the box [lo, hi] (grown by ``margin`` of its size), as a TriMesh.

    Parameters
    ----------
    cameras : V cameras; masks : (V, H, W) bool
    lo, hi : (3,) world box, metres
    resolution : grid points along the box's longest side
    blur_px : Gaussian sigma applied to the silhouettes before sampling (sub-voxel surface)

    Returns
    -------
    TriMesh in the world frame (the largest connected piece kept implicitly: every grid point outside
    any silhouette is carved).
    """
    import igl

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pad = margin * (hi - lo)
    lo, hi = lo - pad, hi + pad
    step = (hi - lo).max() / (resolution - 1)
    n = np.maximum(2, np.ceil((hi - lo) / step).astype(int) + 1)
    axes = [lo[i] + step * np.arange(n[i]) for i in range(3)]
    zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    GV = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)  # x fastest, as igl expects
    field = np.ones(len(GV))
    for cam, m in zip(cameras, masks, strict=True):
        soft = m.astype(np.float32)
        if blur_px > 0:
            soft = cv2.GaussianBlur(soft, (0, 0), blur_px)
        uv, z = cam.project(GV)
        val = _bilinear(soft, uv)
        val[z <= 0] = 0.0
        field = np.minimum(field, val)
    # zero the border so the surface closes
    f3 = field.reshape(n[2], n[1], n[0])
    f3[[0, -1]] = 0
    f3[:, [0, -1]] = 0
    f3[:, :, [0, -1]] = 0
    V, F, _ = igl.marching_cubes(np.ascontiguousarray(f3.ravel()), GV, int(n[0]), int(n[1]), int(n[2]), 0.5)
    if len(F) == 0:
        raise ValueError("visual_hull: the silhouettes carve the whole box (no common volume)")
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    # orient outward: the signed volume must be positive
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    if vol < 0:
        F = F[:, ::-1].copy()
    logger.debug("visual hull: grid %s, %d vertices, %d faces", n.tolist(), len(V), len(F))
    return TriMesh(vertices=V, faces=F)
