"""Pinhole cameras with OpenCV distortion: projection into many cameras at once, undistortion, rays.

Conventions (see :mod:`hmdo_geom.conventions`): ``x_cam = R @ x_world + t`` (``cam_from_world``),
OpenCV axes, pixel (0, 0) at the centre of the top-left pixel, ``size_wh = (width, height)``.
Distortion follows OpenCV's coefficient order ``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]``;
the tilted model (14 coefficients) is not supported.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from hmdo_geom.conventions import scale_K
from hmdo_geom.transforms import rotation_error

#: Distortion vector lengths OpenCV accepts that this model implements.
DIST_LENGTHS = (0, 4, 5, 8, 12)
_NDIST = 12


def _pad_dist(dist: np.ndarray) -> np.ndarray:
    """(..., D) coefficients → (..., 12), zero-padded."""
    dist = np.asarray(dist, dtype=np.float64)
    out = np.zeros(dist.shape[:-1] + (_NDIST,))
    out[..., : dist.shape[-1]] = dist
    return out


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply OpenCV lens distortion to normalised image coordinates.

    Parameters
    ----------
    xy : (..., N, 2) float64
        Ideal normalised coordinates ``(x/z, y/z)``.
    dist : (..., D) float64
        OpenCV coefficients, D in :data:`DIST_LENGTHS`; leading axes broadcast against ``xy``'s.

    Returns
    -------
    (..., N, 2) float64 distorted normalised coordinates.
    """
    d = _pad_dist(dist)[..., None, :]  # (..., 1, 12)
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = (d[..., i] for i in range(_NDIST))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    return np.stack([xd, yd], axis=-1)


def _distort_and_jacobian(xy: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distorted coordinates (N, 2) and their Jacobian entries (N, 4) = (dxd/dx, dxd/dy, dyd/dx, dyd/dy)."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    rad = num / den
    drad = ((k1 + r2 * (2 * k2 + 3 * k3 * r2)) * den - num * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (den * den)
    px = s1 + 2 * s2 * r2
    py = s3 + 2 * s4 * r2
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + r2 * (s1 + s2 * r2)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + r2 * (s3 + s4 * r2)
    j = np.stack([rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x + 2 * x * px,
                  2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * y * px,
                  2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * x * py,
                  rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x + 2 * y * py], axis=1)
    return np.stack([xd, yd], axis=1), j


def undistort_normalized(xy_distorted: np.ndarray, dist: np.ndarray, *, iterations: int = 10) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method with the analytic Jacobian (vectorised).

    Parameters
    ----------
    xy_distorted : (N, 2) float64, distorted normalised coordinates
    dist : (D,) float64, OpenCV coefficients

    Returns
    -------
    (N, 2) float64 ideal normalised coordinates; round-trip error below 1e-12 for realistic lenses.
    """
    target = np.asarray(xy_distorted, dtype=np.float64).reshape(-1, 2)
    d = _pad_dist(np.asarray(dist, dtype=np.float64).reshape(-1))
    if not np.any(d):
        return target.copy()
    xy = target.copy()
    for _ in range(iterations):
        f, j = _distort_and_jacobian(xy, d)
        f -= target
        if np.max(np.abs(f)) < 1e-15:
            break
        a, b, c, e = j.T
        det = a * e - b * c
        det = np.where(np.abs(det) < 1e-15, 1e-15, det)
        xy[:, 0] -= (e * f[:, 0] - b * f[:, 1]) / det
        xy[:, 1] -= (-c * f[:, 0] + a * f[:, 1]) / det
    return xy


def project_points(points: np.ndarray, K: np.ndarray, dist: np.ndarray, R: np.ndarray, t: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into C cameras at once.

    Parameters
    ----------
    points : (N, 3) float64, metres, world frame
    K : (C, 3, 3) float64 intrinsics (skew ``K[0, 1]`` honoured; OpenCV's projectPoints ignores it)
    dist : (C, D) float64 OpenCV distortion
    R : (C, 3, 3) float64 and t : (C, 3) float64, cam_from_world

    Returns
    -------
    uv : (C, N, 2) float64 pixels (OpenCV origin)
    depth : (C, N) float64 z in each camera's frame, metres (≤ 0 means behind the camera)
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {P.shape}")
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (K, R, t))
    X = np.einsum("cij,nj->cni", R, P) + t[:, None, :]  # (C, N, 3)
    z = X[..., 2]
    zs = np.where(np.abs(z) < 1e-300, 1e-300, z)
    xy = X[..., :2] / zs[..., None]
    xyd = distort_normalized(xy, dist)
    u = K[:, None, 0, 0] * xyd[..., 0] + K[:, None, 0, 1] * xyd[..., 1] + K[:, None, 0, 2]
    v = K[:, None, 1, 1] * xyd[..., 1] + K[:, None, 1, 2]
    return np.stack([u, v], axis=-1), z


@dataclass(frozen=True, kw_only=True, eq=False)
class Camera:
    """A calibrated camera.

    Attributes
    ----------
    name : str
    size_wh : (2,) int, (width, height) pixels
    K : (3, 3) float64 intrinsics, pixels
    dist : (D,) float64 OpenCV distortion, D in (0, 4, 5, 8, 12)
    R : (3, 3) float64 rotation, cam_from_world
    t : (3,) float64 translation, cam_from_world, metres
    serial : str, optional hardware serial (capture sessions)
    """

    name: str
    size_wh: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    serial: str = ""

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64)
        dist = np.array(self.dist, dtype=np.float64).reshape(-1)
        R = np.array(self.R, dtype=np.float64)
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        where = f"camera {self.name!r}"
        if K.shape != (3, 3):
            raise ValueError(f"{where}: K: expected shape (3, 3), got {K.shape}")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError(f"{where}: K: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        if dist.size not in DIST_LENGTHS:
            raise ValueError(f"{where}: dist: expected {DIST_LENGTHS} coefficients, got {dist.size}")
        if R.shape != (3, 3):
            raise ValueError(f"{where}: R: expected shape (3, 3), got {R.shape}")
        ortho, det = rotation_error(R)
        if not np.isfinite(ortho) or ortho > 1e-6 or abs(det - 1) > 1e-6:
            raise ValueError(f"{where}: R: not a rotation (max |RᵀR − I| = {ortho:.2e}, det = {det:.6f})")
        if t.shape != (3,):
            raise ValueError(f"{where}: t: expected shape (3,), got {t.shape}")
        w, h = (int(x) for x in self.size_wh)
        if w <= 0 or h <= 0:
            raise ValueError(f"{where}: size_wh: expected positive (width, height), got {tuple(self.size_wh)}")
        for name, value in (("K", K), ("dist", dist), ("R", R), ("t", t)):
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{where}: {name}: contains NaN or inf")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "size_wh", (w, h))

    # -- geometry ---------------------------------------------------------------------------------
    @property
    def center(self) -> np.ndarray:
        """(3,) float64 camera centre in the world frame, metres (``-Rᵀ t``)."""
        return -self.R.T @ self.t

    @property
    def world_from_cam(self) -> tuple[np.ndarray, np.ndarray]:
        return self.R.T, self.center

    @property
    def P(self) -> np.ndarray:
        """(3, 4) float64 projection matrix ``K [R | t]`` (ignores distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def world_to_cam(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points to (N, 3) camera-frame points, metres."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) world points: returns uv (N, 2) pixels and depth (N,) metres."""
        uv, z = project_points(points, self.K[None], self.dist[None], self.R[None], self.t[None])
        return uv[0], z[0]

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: pixel positions inside the image (pixel centres span [-0.5, W-0.5))."""
        w, h = self.size_wh
        uv = np.asarray(uv)
        return ((uv[..., 0] >= -0.5 + margin) & (uv[..., 0] < w - 0.5 - margin)
                & (uv[..., 1] >= -0.5 + margin) & (uv[..., 1] < h - 0.5 - margin))

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixels to (N, 2) ideal normalised coordinates ``(x/z, y/z)``."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        fx, s, cx = self.K[0]
        fy, cy = self.K[1, 1], self.K[1, 2]
        yd = (uv[:, 1] - cy) / fy
        xd = (uv[:, 0] - cx - s * yd) / fx
        return undistort_normalized(np.stack([xd, yd], axis=1), self.dist)

    def undistort_image_points(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixels to the pixels an ideal (distortion-free) camera with the same K sees."""
        xy = self.undistort_pixels(uv)
        fx, s, cx = self.K[0]
        return np.stack([fx * xy[:, 0] + s * xy[:, 1] + cx, self.K[1, 1] * xy[:, 1] + self.K[1, 2]], axis=1)

    def pixel_rays(self, uv: np.ndarray | None = None, *, normalize: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
        """World-frame rays through pixels, distortion included.

        Parameters
        ----------
        uv : (N, 2) float64 pixels, optional
            Default: every pixel centre, row-major, N = W * H (their undistortion is computed once per
        intrinsics and image size and cached: :func:`pixel_grid_normalized`).
        normalize : bool
            Unit directions when True; otherwise scaled so the camera-frame z component is 1
            (a ray caster's hit distance is then the z-depth).

        Returns
        -------
        origins : (N, 3) float64 (the camera centre, repeated), directions : (N, 3) float64
        """
        xy = self.undistort_pixels(uv) if uv is not None else pixel_grid_normalized(self)
        d_cam = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        if normalize:
            d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
        dirs = d_cam @ self.R  # (R.T @ d).T
        return np.broadcast_to(self.center, dirs.shape).copy(), dirs

    def pixel_grid(self) -> np.ndarray:
        """(H, W, 2) float64 pixel-centre coordinates (u = column, v = row)."""
        w, h = self.size_wh
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        return np.stack([u, v], axis=-1)

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (e.g. 0.25 for a quarter of the width)."""
        w, h = self.size_wh
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        return replace(self, K=scale_K(self.K, factor), size_wh=size)

    def with_pose(self, R: np.ndarray, t: np.ndarray) -> Camera:
        """The same camera moved to ``cam_from_world = (R, t)``."""
        return replace(self, R=R, t=t)


#: bytes of undistorted pixel grids :func:`pixel_grid_normalized` keeps (16 B a pixel: 2048×1536 is 50 MB)
GRID_CACHE_BYTES = 256 << 20
_GRIDS: OrderedDict[tuple, np.ndarray] = OrderedDict()
_GRIDS_LOCK = threading.Lock()


def pixel_grid_normalized(camera: Camera) -> np.ndarray:
    """(W·H, 2) float64 ideal normalised coordinates ``(x/z, y/z)`` of every pixel centre, row-major.

    :meth:`Camera.undistort_pixels` of :meth:`Camera.pixel_grid`, computed once per intrinsics, distortion
    and image size (the pose does not enter) and kept in a least-recently-used cache of at most
    :data:`GRID_CACHE_BYTES`; the same values as the uncached computation, bit for bit. The returned array
    is read-only (shared between callers).
    """
    key = (camera.size_wh, camera.K.tobytes(), _pad_dist(camera.dist).tobytes())
    with _GRIDS_LOCK:
        xy = _GRIDS.get(key)
        if xy is not None:
            _GRIDS.move_to_end(key)
            return xy
    xy = camera.undistort_pixels(camera.pixel_grid().reshape(-1, 2))
    xy.setflags(write=False)
    with _GRIDS_LOCK:
        _GRIDS[key] = xy
        total = sum(a.nbytes for a in _GRIDS.values())
        while len(_GRIDS) > 1 and total > GRID_CACHE_BYTES:
            total -= _GRIDS.popitem(last=False)[1].nbytes
    return xy


def clear_pixel_grid_cache() -> None:
    """Empty the cache of :func:`pixel_grid_normalized` (frees its memory)."""
    with _GRIDS_LOCK:
        _GRIDS.clear()


def stack_cameras(cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Arrays for :func:`project_points`: K (C,3,3), dist (C,12), R (C,3,3), t (C,3)."""
    return (np.stack([c.K for c in cameras]), np.stack([_pad_dist(c.dist) for c in cameras]),
            np.stack([c.R for c in cameras]), np.stack([c.t for c in cameras]))
