"""Confidence-weighted multi-view triangulation of hand keypoints with RANSAC over view pairs (Eq. 1).

Eq. 1 of the paper finds each 3D keypoint ``k`` from the views ``N`` whose 2D confidence exceeds a
threshold (0.6) by the DLT: the cross product ``[x_n]× Π_n (R_n k + T_n)`` of the observed homogeneous
point with the projected one vanishes. In undistorted normalised coordinates ``(x, y)`` each view gives
two rows ``r1 = x p3 − p1`` and ``r2 = y p3 − p2`` (``p_i`` the rows of ``[R | t]``), and
``r · (k, 1) = z (x − x̂)``: the algebraic residual is the image residual times the depth ``z``.

Method, vectorised over every keypoint of every frame at once (no Python loop over points):

1. Views with a finite point and ``confidence >= min_confidence`` are *usable*; keypoints with fewer
   than ``min_views`` usable views get NaN (status ``TOO_FEW_VIEWS``).
2. Each view's 4×4 normal matrix ``A_v = s² (r1 r1ᵀ + r2 r2ᵀ)`` is a linear combination of four
   per-camera constant matrices with per-point coefficients ``s², −s² x, −s² y, s² (x² + y²)``, so the
   sum over views is one matrix product; the inhomogeneous 3×3 system (``k₄ = 1``) is solved in
   closed form (adjugate), stacked over points.
3. Row scale ``s = w f / z``: confidence ``w`` (``weighted``), focal length ``f`` and the depth ``z``
   of the previous estimate (``reweight_iterations`` passes), so the rows measure ideal-pixel error
   and the solve is one Gauss–Newton step of the weighted reprojection error.
4. RANSAC (``ransac``): hypothesis 0 is the all-view fit; then two-view hypotheses in a fixed
   round-robin order (rounds of disjoint pairs, so o wrong views spoil at most o pairs of a round),
   scored by MSAC (``Σ min(e², τ²)``, pixel² over usable views, a view behind the camera counts τ²).
   A point stops once the adaptive RANSAC bound ``(1 − ŵ²)^k ≤ 1 − success_probability`` holds
   (``ŵ`` its best inlier ratio, ``k`` the pairs tried) or its pairs run out; a point whose
   hypothesis 0 already has every usable view as inlier needs no pair. The best hypothesis's inliers
   are refitted (step 3), inliers re-evaluated against the refit and refitted once more if they
   changed (local optimisation). Deterministic: no random numbers.
5. Outputs: the point, the inlier views used, the RMS reprojection error in real (distorted) pixels
   over them, and a 1-σ uncertainty (below).

Inlier threshold τ: ``inlier_threshold_px`` pixels of the images the keypoints were detected in;
when None, ``inlier_threshold_fraction`` × each camera's image diagonal (0.01 → 25.6 px at the
paper's 2048×1536, about 4σ of its σ = 6 px detector noise; 6.4 px at the 512×384 of scale 0.25).
Residuals for the inlier test are in ideal pixels (``f ×`` undistorted normalised error), which
differ from distorted pixels by the lens's local magnification (under 1 % for the synthetic rig).

Uncertainty: the Gauss–Newton normal matrix of the pixel reprojection error at the solution is the
``M`` of step 3 (rows scaled by ``w f / z``), so the linearised covariance is ``σ² M⁻¹`` with ``σ`` the
pixel noise of a confidence-1 observation, estimated as
``σ² = max(noise_floor_px², Σ (w e)² / Σ w² · 2n / (2n − 3))`` (residual variance with 3 of the 2n
degrees of freedom spent, floored so exact data still reports the geometry's conditioning).
``uncertainty = σ sqrt(trace M⁻¹)`` metres, the RMS radius of the 3D error ellipsoid; it grows as
views are removed (``M`` shrinks in the Loewner order) and with baseline-poor view sets.

Backends (``TriangulationOptions.backend``): NumPy, stacked over all points in blocks of 16,384, and
numba (:mod:`hmdo_geom.hand.triangulate_numba`, optional), the same algorithm compiled point by point
and run in threads, about 5× faster per core; ``auto`` picks numba for large batches when installed.
On the shared 2-core machine the numba path triangulates ~11,000 frames/s of 21 keypoints × 10 views
with RANSAC per core of CPU time (``benchmarks/hand_triangulation.py``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum, StrEnum

import numpy as np

from hmdo_geom.camera import Camera, project_points, stack_cameras

log = logging.getLogger(__name__)

__all__ = ["Triangulation", "TriangulationBackend", "TriangulationOptions", "TriangulationStatus", "pair_schedule",
           "triangulate"]

# unique entries of a symmetric 4×4 used by the inhomogeneous solve: M (00 01 02 11 12 22), b (03 13 23)
_IJ = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2), (0, 3), (1, 3), (2, 3))
_CHUNK = 16384  # points per block: keeps the working set in cache
_NUMBA_MIN_POINTS = 20_000  # backend "auto": batches from this size compile and use the numba kernel
_MIN_POINTS_PER_THREAD = 4096  # numba backend: smaller batches run in one thread


class TriangulationStatus(IntEnum):
    """Per-keypoint outcome of :func:`triangulate`."""

    OK = 0
    TOO_FEW_VIEWS = 1  # fewer than min_views usable views
    DEGENERATE = 2  # the usable rays are (nearly) parallel: the normal matrix is singular
    NO_CONSENSUS = 3  # RANSAC found fewer than min_views mutually consistent views


class TriangulationBackend(StrEnum):
    """Implementation of :func:`triangulate`: the same algorithm and results either way."""

    AUTO = "auto"  # numba when installed and the batch is large (or the kernel already compiled), else numpy
    NUMPY = "numpy"  # stacked array operations over all points
    NUMBA = "numba"  # a compiled point-by-point kernel, about 5x faster (compiled once, cached on disk)


@dataclass(frozen=True, kw_only=True)
class TriangulationOptions:
    """Parameters of :func:`triangulate`.

    Attributes
    ----------
    min_confidence : float
        Views whose keypoint confidence is below it are not used (the paper's 0.6).
    min_views : int
        Keypoints with fewer usable (and, with RANSAC, inlier) views are NaN; at least 2.
    weighted : bool
        Scale each view's DLT rows by its confidence.
    ransac : bool
        Reject wrong views by RANSAC over view pairs (needs at least 3 usable views to act).
    inlier_threshold_px : float or None
        Inlier reprojection threshold, pixels of the keypoint images; None: ``inlier_threshold_fraction``
        times each camera's image diagonal.
    inlier_threshold_fraction : float
        Used when ``inlier_threshold_px`` is None (0.01 → 25.6 px at 2048×1536, 6.4 px at 512×384).
    max_hypotheses : int or None
        Most two-view hypotheses per keypoint, in the order of :func:`pair_schedule`; None: all
        ``V (V − 1) / 2`` pairs (45 for 10 views).
    success_probability : float
        Adaptive stop: a keypoint stops after k pairs once ``(1 − ŵ²)^k ≤ 1 − success_probability``;
        1.0 tries every pair (exhaustive, slower).
    reweight_iterations : int
        Depth-reweighted re-solves (step 3 of the module notes); 0 gives the plain algebraic DLT.
    noise_floor_px : float
        Lower bound of the pixel noise σ in the uncertainty, pixels.
    min_determinant : float
        Relative determinant ``det M / (trace M / 3)³`` below which the solve is called degenerate.
    backend : TriangulationBackend
        ``numpy``, ``numba`` or ``auto``: numba when it is installed and either the batch holds at least
        20,000 keypoints (about 1,000 hand frames, where its one-time compile of 15–60 s pays back; the
        machine code is then cached on disk) or the kernel is already compiled in this process.
        Results agree to rounding.
    threads : int or None
        numba backend: threads over blocks of at least 4096 keypoints (None: every CPU core).
    """

    min_confidence: float = 0.6
    min_views: int = 2
    weighted: bool = True
    ransac: bool = True
    inlier_threshold_px: float | None = None
    inlier_threshold_fraction: float = 0.01
    max_hypotheses: int | None = None
    success_probability: float = 0.999
    reweight_iterations: int = 1
    noise_floor_px: float = 0.5
    min_determinant: float = 1e-12
    backend: TriangulationBackend = TriangulationBackend.AUTO
    threads: int | None = None

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "backend", TriangulationBackend(self.backend))
        except ValueError:
            raise ValueError(f"backend: expected one of {[b.value for b in TriangulationBackend]}, "
                             f"got {self.backend!r}") from None
        if self.min_views < 2:
            raise ValueError(f"min_views: expected at least 2, got {self.min_views}")
        if self.inlier_threshold_px is not None and not self.inlier_threshold_px > 0:
            raise ValueError(f"inlier_threshold_px: expected > 0 or None, got {self.inlier_threshold_px}")
        if not self.inlier_threshold_fraction > 0:
            raise ValueError(f"inlier_threshold_fraction: expected > 0, got {self.inlier_threshold_fraction}")
        if self.max_hypotheses is not None and self.max_hypotheses < 1:
            raise ValueError(f"max_hypotheses: expected >= 1 or None, got {self.max_hypotheses}")
        if not 0 < self.success_probability <= 1:
            raise ValueError(f"success_probability: expected in (0, 1], got {self.success_probability}")
        if self.reweight_iterations < 0:
            raise ValueError(f"reweight_iterations: expected >= 0, got {self.reweight_iterations}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads: expected >= 1 or None, got {self.threads}")
        if self.noise_floor_px < 0:
            raise ValueError(f"noise_floor_px: expected >= 0, got {self.noise_floor_px}")

    def thresholds_px(self, cameras: Sequence[Camera]) -> np.ndarray:
        """(V,) float64 inlier thresholds in pixels, one per camera."""
        if self.inlier_threshold_px is not None:
            return np.full(len(cameras), float(self.inlier_threshold_px))
        return np.array([self.inlier_threshold_fraction * float(np.hypot(*c.size_wh)) for c in cameras])


@dataclass(frozen=True, kw_only=True)
class Triangulation:
    """Result of :func:`triangulate` (F frames, V views, K keypoints).

    Attributes
    ----------
    points : (F, K, 3) float64, metres, world frame; NaN where ``status != OK``
    used : (F, V, K) bool, the inlier views the point was fitted to
    reprojection_error_px : (F, K) float64, RMS over the used views, distorted pixels; NaN where no point
    uncertainty : (F, K) float64, metres, 1-σ RMS radius of the linearised 3D covariance; NaN where no point
    n_views : (F, K) int64, number of used views (0 where no point)
    n_valid : (F, K) int64, number of usable views (finite, confidence >= min_confidence)
    status : (F, K) int8, :class:`TriangulationStatus` codes
    threshold_px : (V,) float64, the inlier thresholds applied
    """

    points: np.ndarray
    used: np.ndarray
    reprojection_error_px: np.ndarray
    uncertainty: np.ndarray
    n_views: np.ndarray
    n_valid: np.ndarray
    status: np.ndarray
    threshold_px: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """(F, K) bool: keypoints with a point."""
        return self.status == TriangulationStatus.OK

    def summary(self) -> dict:
        """Counts per status and mean error/uncertainty over the triangulated keypoints (JSON-ready)."""
        ok = self.ok
        counts = {s.name.lower(): int(np.sum(self.status == s)) for s in TriangulationStatus}
        return {"n_keypoints": int(ok.size), **counts,
                "mean_views": float(self.n_views[ok].mean()) if ok.any() else None,
                "mean_reprojection_error_px": float(self.reprojection_error_px[ok].mean()) if ok.any() else None,
                "mean_uncertainty": float(self.uncertainty[ok].mean()) if ok.any() else None}


def pair_schedule(n_views: int) -> list[tuple[int, int]]:
    """Every view pair once, in rounds of disjoint pairs (the circle method of round-robin tournaments).

    Parameters
    ----------
    n_views : int

    Returns
    -------
    list of (i, j), i < j, ``n_views (n_views − 1) / 2`` pairs; each block of ``n_views // 2`` consecutive
    pairs (one round) uses every view at most once.
    """
    ids = list(range(n_views)) + ([-1] if n_views % 2 else [])
    n = len(ids)
    out: list[tuple[int, int]] = []
    for _ in range(n - 1):
        for k in range(n // 2):
            a, b = ids[k], ids[n - 1 - k]
            if a >= 0 and b >= 0:
                out.append((min(a, b), max(a, b)))
        ids = [ids[0], ids[-1], *ids[1:-1]]
    return out


def _check_inputs(cameras, points_2d, confidence) -> tuple[list[Camera], np.ndarray, np.ndarray]:
    cams = list(cameras)
    if not cams or not all(isinstance(c, Camera) for c in cams):
        raise ValueError(f"cameras: expected a non-empty sequence of Camera, got {type(cameras).__name__}")
    x = np.asarray(points_2d, dtype=np.float64)
    if x.ndim == 3:
        x = x[None]
    if x.ndim != 4 or x.shape[-1] != 2:
        raise ValueError(f"points_2d: expected shape (F, V, K, 2) or (V, K, 2), got {np.shape(points_2d)}")
    if x.shape[1] != len(cams):
        raise ValueError(f"points_2d: shape {np.shape(points_2d)} has {x.shape[1]} views but {len(cams)} cameras "
                         f"were given ({[c.name for c in cams]})")
    if confidence is None:
        c = np.ones(x.shape[:3])
    else:
        c = np.asarray(confidence, dtype=np.float64)
        if c.ndim == 2:
            c = c[None]
        if c.shape != x.shape[:3]:
            raise ValueError(f"confidence: expected shape {x.shape[:3]} (F, V, K) to match points_2d "
                             f"{np.shape(points_2d)}, got {np.shape(confidence)}")
    return cams, x, c


def _undistort(uv: np.ndarray, Ks: np.ndarray, dist: np.ndarray, iterations: int = 10
               ) -> tuple[np.ndarray, np.ndarray]:
    """Distorted pixels (N, V, 2) to ideal normalised coordinates x, y (N, V), all views at once.

    The Newton iteration of :meth:`hmdo_geom.camera.Camera.undistort_pixels` with the analytic Jacobian,
    broadcast over views (its per-camera call dominated the cost of small batches).
    """
    fx, sk, cx = Ks[:, 0, 0], Ks[:, 0, 1], Ks[:, 0, 2]
    ty = (uv[..., 1] - Ks[:, 1, 2]) / Ks[:, 1, 1]
    tx = (uv[..., 0] - cx - sk * ty) / fx
    if not np.any(dist):
        return tx, ty
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = dist.T
    x, y = tx.copy(), ty.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        rad = num / den
        drad = ((k1 + r2 * (2 * k2 + 3 * k3 * r2)) * den - num * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (den * den)
        px = s1 + 2 * s2 * r2
        py = s3 + 2 * s4 * r2
        ex = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + r2 * (s1 + s2 * r2) - tx
        ey = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + r2 * (s3 + s4 * r2) - ty
        if max(np.max(np.abs(ex), initial=0.0), np.max(np.abs(ey), initial=0.0)) < 1e-15:
            break
        a = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x + 2 * x * px
        b = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * y * px
        c = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * x * py
        e = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x + 2 * y * py
        det = a * e - b * c
        det = np.where(np.abs(det) < 1e-15, 1e-15, det)
        x -= (e * ex - b * ey) / det
        y -= (-c * ex + a * ey) / det
    return x, y


def _coefficient_matrices(Pn: np.ndarray) -> np.ndarray:
    """(V, 4, 9): per camera, the 9 normal-matrix entries of the coefficient basis (s², −s²x, −s²y, s²q)."""
    p1, p2, p3 = Pn[:, 0], Pn[:, 1], Pn[:, 2]
    out = np.empty((len(Pn), 4, 9))
    for c, (i, j) in enumerate(_IJ):
        out[:, 0, c] = p1[:, i] * p1[:, j] + p2[:, i] * p2[:, j]
        out[:, 1, c] = p3[:, i] * p1[:, j] + p1[:, i] * p3[:, j]
        out[:, 2, c] = p3[:, i] * p2[:, j] + p2[:, i] * p3[:, j]
        out[:, 3, c] = p3[:, i] * p3[:, j]
    return out


def _coefficients(s: np.ndarray, x: np.ndarray, y: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N, V, 4) coefficients of the basis for row scales s (N, V)."""
    s2 = s * s
    return np.stack([s2, -s2 * x, -s2 * y, s2 * q], axis=-1)


def _solve(A: np.ndarray, min_det: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form solve of stacked symmetric 3×3 systems.

    A : (N, 9) entries (M00 M01 M02 M11 M12 M22 b0 b1 b2). Returns X (N, 3) (NaN where degenerate),
    trace(M⁻¹) (N,) and the degenerate mask (N,).
    """
    a, b, c, d, e, f, g0, g1, g2 = A.T
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    scale = (a + d + f) / 3.0
    bad = ~(det > min_det * scale * scale * scale)
    inv = 1.0 / np.where(bad, 1.0, det)
    X = np.empty((len(A), 3))
    X[:, 0] = -(c00 * g0 + c01 * g1 + c02 * g2) * inv
    X[:, 1] = -(c01 * g0 + c11 * g1 + c12 * g2) * inv
    X[:, 2] = -(c02 * g0 + c12 * g1 + c22 * g2) * inv
    X[bad] = np.nan
    return X, (c00 + c11 + c22) * inv, bad


class _Block:
    """Per-block arrays shared by the solver steps (N points, V views)."""

    def __init__(self, xn, yn, usable, w, Pn, Cb, f, tau2, opt: TriangulationOptions):
        self.x, self.y, self.usable, self.w = xn, yn, usable, w  # (N, V)
        self.q = xn * xn + yn * yn
        self.Pn, self.Cb, self.f, self.tau2, self.opt = Pn, Cb, f, tau2, opt
        # (4, 3V) so that Xh @ PT = [z_0..z_V-1, x̂_0.., ŷ_0..] (camera-frame coordinates)
        self.PT = np.concatenate([Pn[:, 2], Pn[:, 0], Pn[:, 1]], axis=0).T.copy()

    def camera_coords(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        V = len(self.Pn)
        C = X @ self.PT[:3] + self.PT[3]
        return C[:, :V], C[:, V:2 * V], C[:, 2 * V:]

    def residuals(self, X: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Squared ideal-pixel residuals (N, V) (inf behind a camera or for NaN X) and depths (N, V)."""
        z, xc, yc = self.camera_coords(X)
        x, y = (self.x, self.y) if rows is None else (self.x[rows], self.y[rows])
        dx = x * z - xc
        dy = y * z - yc
        with np.errstate(invalid="ignore", divide="ignore"):
            e2 = (dx * dx + dy * dy) / (z * z) * (self.f * self.f)
        e2[~(z > 0)] = np.inf
        return e2, z

    def normal(self, s: np.ndarray, rows=slice(None)) -> np.ndarray:
        """(n, 9) summed normal-matrix entries for row scales s (n, V)."""
        c = _coefficients(s, self.x[rows], self.y[rows], self.q[rows])
        return c.reshape(len(c), -1) @ self.Cb.reshape(-1, 9)

    def fit(self, sel: np.ndarray, rows: np.ndarray | slice = slice(None), *, algebraic: bool = False
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Weighted, depth-reweighted DLT on the views ``sel`` (n, V) bool of the points ``rows``.

        Returns X (n, 3) (NaN where degenerate), trace of the pixel-scaled M⁻¹ (n,), degenerate mask (n,);
        ``algebraic``: the first (confidence-weighted algebraic) solve only, its trace unscaled.
        """
        s0 = np.where(sel, self.w[rows], 0.0)
        X, tr, bad = _solve(self.normal(s0, rows), self.opt.min_determinant)
        if algebraic:
            return X, tr, bad
        iters = self.opt.reweight_iterations
        for k in range(max(1, iters)):
            z = self.camera_coords(np.where(bad[:, None], 0.0, X))[0]
            s = s0 * self.f / np.where(z > 1e-9, z, np.inf)
            Xk, tr, badk = _solve(self.normal(s, rows), self.opt.min_determinant)
            if k < iters:  # with no reweighting, the pass only gives the pixel-scaled covariance
                X, bad = Xk, bad | badk
        return X, tr, bad


def _ransac(b: _Block, X0: np.ndarray, pairs: list[tuple[int, int]], opt: TriangulationOptions
            ) -> tuple[np.ndarray, np.ndarray]:
    """Best-hypothesis inlier masks (N, V) for the block; X0 the all-view fit (N, 3)."""
    N, V = b.usable.shape
    n_valid = b.usable.sum(axis=1)
    e2, _ = b.residuals(np.where(np.isnan(X0), 0.0, X0))
    e2[np.isnan(X0[:, 0])] = np.inf
    inl = (e2 < b.tau2) & b.usable
    cost = np.where(b.usable, np.minimum(e2, b.tau2), 0.0).sum(axis=1)
    best_inl, best_cost = inl, cost
    n_best = inl.sum(axis=1)
    tried = np.zeros(N, dtype=np.int64)
    log_fail = np.log1p(-opt.success_probability) if opt.success_probability < 1 else -np.inf
    n_pairs_max = n_valid * (n_valid - 1) // 2
    if opt.max_hypotheses is not None:
        n_pairs_max = np.minimum(n_pairs_max, opt.max_hypotheses)
    active = np.flatnonzero((n_valid >= 3) & (n_best < n_valid))
    A_view = np.matmul(_coefficients(b.w, b.x, b.y, b.q).transpose(1, 0, 2), b.Cb)  # (V, N, 9) per view
    round_len = max(1, V // 2)
    for start in range(0, len(pairs), round_len):
        if active.size == 0:
            break
        rnd = pairs[start:start + round_len]
        u = b.usable[active]
        for i, j in rnd:
            ok = u[:, i] & u[:, j] & (tried[active] < n_pairs_max[active])
            if not ok.any():
                continue
            rows = active[ok]
            tried[rows] += 1
            X, _, bad = _solve(A_view[i, rows] + A_view[j, rows], opt.min_determinant)
            e2, _ = b.residuals(np.where(bad[:, None], 0.0, X), rows)
            e2[bad] = np.inf
            uu = b.usable[rows]
            c = np.where(uu, np.minimum(e2, b.tau2), 0.0).sum(axis=1)
            better = c < best_cost[rows]
            if better.any():
                r = rows[better]
                best_cost[r] = c[better]
                best_inl[r] = (e2[better] < b.tau2) & uu[better]
                n_best[r] = best_inl[r].sum(axis=1)
        ratio = n_best[active] / n_valid[active]
        with np.errstate(divide="ignore"):
            bound = tried[active] * np.log1p(-np.minimum(ratio * ratio, 1 - 1e-16))
        done = (bound <= log_fail) | (n_best[active] >= n_valid[active]) | (tried[active] >= n_pairs_max[active])
        active = active[~done]
    return best_inl


def _triangulate_block(b: _Block, opt: TriangulationOptions, pairs) -> tuple[np.ndarray, ...]:
    N, V = b.usable.shape
    n_valid = b.usable.sum(axis=1)
    status = np.zeros(N, dtype=np.int8)
    status[n_valid < opt.min_views] = TriangulationStatus.TOO_FEW_VIEWS
    used = b.usable.copy()
    if not opt.ransac:
        X, tr, bad = b.fit(b.usable)
    else:  # the all-view fit is hypothesis 0: the algebraic solve suffices where RANSAC follows
        X, tr, bad = b.fit(b.usable, algebraic=True)
        go = (n_valid >= 3) & ~bad
        rest = np.flatnonzero(~go)
        if rest.size:
            X[rest], tr[rest], bad[rest] = b.fit(b.usable[rest], rest)
        cand = np.flatnonzero(go)
        if cand.size:
            sub = _Block(b.x[cand], b.y[cand], b.usable[cand], b.w[cand], b.Pn, b.Cb, b.f, b.tau2, opt)
            inl = _ransac(sub, X[cand], pairs, opt)
            Xr, trr, badr = sub.fit(inl)
            # local optimisation: inliers of the refit, refit once more where they changed
            e2, _ = sub.residuals(np.where(badr[:, None], 0.0, Xr))
            inl2 = (e2 < sub.tau2) & sub.usable & ~badr[:, None]
            chg = np.flatnonzero(np.any(inl2 != inl, axis=1) & (inl2.sum(axis=1) >= opt.min_views))
            if chg.size:
                inl[chg] = inl2[chg]
                X2, tr2, bad2 = sub.fit(inl[chg], rows=chg)
                Xr[chg], trr[chg], badr[chg] = X2, tr2, bad2
            few = inl.sum(axis=1) < opt.min_views
            badr |= few
            X[cand], tr[cand], used[cand] = Xr, trr, inl
            st = np.where(few, TriangulationStatus.NO_CONSENSUS, np.where(badr, TriangulationStatus.DEGENERATE, 0))
            status[cand] = np.maximum(status[cand], st)
            bad[cand] = badr
    status[(status == 0) & bad] = TriangulationStatus.DEGENERATE
    fail = status != 0
    X[fail] = np.nan
    used[fail] = False
    tr[fail] = np.nan
    # pixel noise for the uncertainty: weighted residual variance with 3 dof spent, floored
    e2, _ = b.residuals(np.where(fail[:, None], 0.0, X))
    n = used.sum(axis=1)
    wu = np.where(used, b.w, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = (wu * wu * np.where(used, e2, 0.0)).sum(axis=1) / (wu * wu).sum(axis=1)
        var = var * (2 * n) / np.maximum(2 * n - 3, 1)
    sigma2 = np.maximum(opt.noise_floor_px ** 2, np.nan_to_num(var, nan=0.0, posinf=0.0))
    unc = np.sqrt(sigma2 * tr)
    return X, used, n, n_valid, status, unc


def triangulate(cameras: Sequence[Camera], points_2d: np.ndarray, confidence: np.ndarray | None,
                options: TriangulationOptions | None = None) -> Triangulation:
    """Triangulate keypoints seen by several calibrated cameras (Eq. 1), robust to wrong views.

    Parameters
    ----------
    cameras : sequence of Camera (or a Rig), in view order, at the scale of the keypoint images
    points_2d : (F, V, K, 2) or (V, K, 2) float64, distorted pixels (OpenCV origin); NaN where missing
    confidence : (F, V, K) or (V, K) float64 in [0, 1], or None (all 1); NaN counts as missing
    options : TriangulationOptions

    Returns
    -------
    Triangulation with (F, ...) arrays (F = 1 for single-frame input). See the module notes for the
    method, the threshold units and the uncertainty.

    Raises
    ------
    ValueError on shape or camera-count mismatch (the message names the shapes).
    """
    opt = options or TriangulationOptions()
    cams, x2d, conf = _check_inputs(cameras, points_2d, confidence)
    F, V, K, _ = x2d.shape
    N = F * K
    Pn = np.stack([np.hstack([c.R, c.t[:, None]]) for c in cams])  # (V, 3, 4) normalised projections
    f = np.array([np.sqrt(c.K[0, 0] * c.K[1, 1]) for c in cams])
    thr = opt.thresholds_px(cams)
    pairs = pair_schedule(V)
    X = np.full((N, 3), np.nan)
    n_views = np.zeros(N, dtype=np.int64)
    n_valid = np.zeros(N, dtype=np.int64)
    status = np.zeros(N, dtype=np.int8)
    unc = np.full(N, np.nan)
    err = np.full(N, np.nan)
    kernel = _kernel(opt.backend, N)
    if kernel is not None:  # the compiled kernel reads the (F, V, K) layout as it is
        used_fvk = np.zeros((F, V, K), dtype=bool)
        Ks, dist, Rs, ts = stack_cameras(cams)
        log_fail = np.log1p(-opt.success_probability) if opt.success_probability < 1 else -np.inf
        consts = (Ks, dist, Rs, ts, Pn, f, thr * thr, np.array(pairs, dtype=np.int64).reshape(-1, 2),
                  float(opt.min_confidence), int(opt.min_views), bool(opt.weighted), bool(opt.ransac),
                  int(opt.max_hypotheses or 0), float(log_fail), int(opt.reweight_iterations),
                  float(opt.noise_floor_px ** 2), float(opt.min_determinant))
        x2d, conf = np.ascontiguousarray(x2d), np.ascontiguousarray(conf)

        def run(r: slice) -> None:
            p = slice(r.start * K, r.stop * K)
            kernel(x2d[r], conf[r], *consts, X[p], used_fvk[r], err[p], unc[p], n_views[p], n_valid[p], status[p])

        n_threads = max(1, min(opt.threads or (os.cpu_count() or 1), N // _MIN_POINTS_PER_THREAD, F))
        edges = np.linspace(0, F, n_threads + 1).astype(int)
        blocks = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
        if n_threads == 1:
            run(blocks[0])
        else:  # the kernel releases the GIL: blocks of frames in threads
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(n_threads) as pool:
                list(pool.map(run, blocks))
        return _result(F, K, X, used_fvk, err, unc, n_views, n_valid, status, thr)
    # NumPy: (N, V) layout, point-major, views contiguous
    uv = x2d.transpose(0, 2, 1, 3).reshape(N, V, 2)
    cf = conf.transpose(0, 2, 1).reshape(N, V)
    Cb = _coefficient_matrices(Pn)
    used = np.zeros((N, V), dtype=bool)
    usable = np.isfinite(uv).all(axis=2) & np.isfinite(cf) & (cf >= opt.min_confidence)
    xn, yn = _undistort(np.where(usable[..., None], uv, 0.0), *stack_cameras(cams)[:2])
    w = np.where(usable, np.clip(np.nan_to_num(cf), 0.0, None) if opt.weighted else 1.0, 0.0)
    for s in range(0, N, _CHUNK):
        r = slice(s, min(N, s + _CHUNK))
        blk = _Block(xn[r], yn[r], usable[r], w[r], Pn, Cb, f, thr * thr, opt)
        X[r], used[r], n_views[r], n_valid[r], status[r], unc[r] = _triangulate_block(blk, opt, pairs)
    # RMS reprojection error in real (distorted) pixels over the used views
    ok = np.flatnonzero(status == 0)
    if ok.size:
        Ks, dist, Rs, ts = stack_cameras(cams)
        proj, _ = project_points(X[ok], Ks, dist, Rs, ts)  # (V, n, 2)
        d2 = ((proj.transpose(1, 0, 2) - uv[ok]) ** 2).sum(axis=2)
        u = used[ok]
        err[ok] = np.sqrt(np.where(u, d2, 0.0).sum(axis=1) / u.sum(axis=1))
    V = used.shape[1]
    return _result(F, K, X, used.reshape(F, K, V).transpose(0, 2, 1).copy(), err, unc, n_views, n_valid, status, thr)


def _kernel(backend: TriangulationBackend, n_points: int):
    """The compiled kernel when the backend asks for it (``auto``: large batches, numba installed), else None."""
    if backend == TriangulationBackend.NUMPY:
        return None
    from hmdo_geom.hand.triangulate_numba import has_numba, numba_kernel

    if backend == TriangulationBackend.NUMBA:
        return numba_kernel()
    if not (n_points >= _NUMBA_MIN_POINTS or numba_kernel.cache_info().currsize > 0) or not has_numba():
        return None
    try:
        return numba_kernel()
    except Exception as exc:  # noqa: BLE001 - a broken numba install must not stop the pipeline
        log.warning("numba kernel unavailable (%s); using the numpy backend", exc)
        return None


def _result(F, K, X, used, err, unc, n_views, n_valid, status, thr) -> Triangulation:
    """Assemble the result; ``used`` (F, V, K), the rest flat over the F × K points."""
    if log.isEnabledFor(logging.DEBUG):
        log.debug("triangulated %d keypoints: %s", F * K, np.bincount(status, minlength=4).tolist())
    return Triangulation(points=X.reshape(F, K, 3), used=used,
                         reprojection_error_px=err.reshape(F, K), uncertainty=unc.reshape(F, K),
                         n_views=n_views.reshape(F, K), n_valid=n_valid.reshape(F, K),
                         status=status.reshape(F, K), threshold_px=thr)
