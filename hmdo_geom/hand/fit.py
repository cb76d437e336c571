"""Multi-view hand fit (Eq. 2–3): the pose θ that explains the 2D keypoints and the triangulated 3D ones.

Per frame, with the shape fixed, minimise over the anatomical pose θ (28 parameters, radians and metres)

    Σ_j ( Σ_{n ∈ N_j} ρ(‖x_{j,n} − P_n(f_j(θ))‖² / σ_px²)  +  ‖k_j − f_j(θ)‖² / σ_3d² )  +  ‖θ − θ_prev‖²_prior

where ``x_{j,n}`` are the 2D detections of keypoint ``j`` in view ``n`` whose confidence reaches the
threshold (Eq. 1's valid views), ``k_j`` the triangulated keypoints, ``f_j(θ)`` the model's keypoints,
``P_n`` the camera projection and ``ρ`` a robust loss (Huber or Cauchy) on the 2D residuals. The
detections are undistorted once, so the residuals use the pinhole projection ``K [R | t]`` of each
camera, whose Jacobian is chained analytically with the model's keypoint Jacobian (:func:`keypoint_jacobian`,
:meth:`HandModel.keypoint_jacobian` with its per-DoF cross products vectorised). The solver is a bounded
Levenberg–Marquardt (joint limits as box constraints with an active set; the robust loss by iteratively
reweighted least squares on each detection's residual norm); its 28×28 normal equations are built with
``einsum``. (``scipy.optimize.least_squares(method="trf")`` gives the same minima but spends most of its
time in a threaded SVD of the tall Jacobian, 20–50× slower on a shared machine.)

``FitOptions.sigma_px`` should be the detector's pixel noise at the keypoint images' scale: 2D residuals
are measured in units of it and the robust loss starts at ``loss_scale`` of them.

With ``FitOptions.keypoint_definition`` other than ``"model"``, ``f_j(θ)`` is the *detector's* keypoint
``j`` predicted by the model (:mod:`.keypoint_definition`: the model's keypoint plus an offset rigid with
its bone), in the 2D and 3D terms and the palm alignment alike; the reported joints and keypoints stay the
model's own.

Initialisation: the previous frame's θ, or on the first frame a rigid alignment (Kabsch) of the
model's palm (wrist, thumb CMC and the four finger MCPs) to the triangulated palm keypoints, then a
global-pose-only solve before the full one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.hand.keypoint_definition import DEFINITIONS, detector_keypoints, load_definition, rest_offsets
from hmdo_geom.hand.model import HandModel, keypoints_moved_by
from hmdo_geom.hand.skeleton import anatomical_dofs
from hmdo_geom.transforms import matrix_to_rotvec

logger = logging.getLogger(__name__)

#: keypoints of the rigid palm: wrist, thumb CMC, index/middle/ring/little MCP
PALM_KEYPOINTS = (0, 1, 5, 9, 13, 17)
N_KP = 21


class RobustLoss(StrEnum):
    """Robust loss on the 2D residual norms (names as in ``scipy.optimize.least_squares``)."""

    LINEAR = "linear"
    HUBER = "huber"
    SOFT_L1 = "soft_l1"
    CAUCHY = "cauchy"


@dataclass(frozen=True, kw_only=True)
class FitOptions:
    """Options of :func:`fit_hand`.

    Attributes
    ----------
    min_confidence : float, a 2D detection counts when its confidence reaches this (the paper's 0.6)
    sigma_px : float, pixels, expected 2D detection noise; 2D residuals are divided by it
    sigma_3d : float, metres, weight of the triangulated keypoints (residual / sigma_3d)
    prior_sigma : float, radians, pull of the joint angles towards the initial θ (warm start); 0 disables
    loss : RobustLoss on all residuals, in units of sigma
    loss_scale : float, residuals (in sigma) beyond this are down-weighted by the robust loss
    confidence_weighting : bool, scale each 2D residual by sqrt(confidence)
    max_iterations : int, function evaluations of the solve
    tolerance : float, relative cost / step tolerance of the solve
    min_observations : int, fewest valid 2D detections plus triangulated keypoints for a fit
    min_palm_points : int, fewest triangulated palm keypoints for the palm-alignment initialisation
    keypoint_definition : str, what the detections' keypoints are: ``"model"`` (the model's keypoints) or a
        detector's definition (``"mediapipe"``, :mod:`hmdo_geom.hand.keypoint_definition`), whose offsets
        the fit adds to the model's keypoints before comparing them with the detections
    """

    min_confidence: float = 0.6
    sigma_px: float = 2.0
    sigma_3d: float = 0.01
    prior_sigma: float = 1.0
    loss: RobustLoss = RobustLoss.HUBER
    loss_scale: float = 2.5
    confidence_weighting: bool = True
    max_iterations: int = 50
    tolerance: float = 1e-6
    min_observations: int = 12
    min_palm_points: int = 3
    keypoint_definition: str = "model"

    def __post_init__(self) -> None:
        RobustLoss(self.loss)
        if self.keypoint_definition not in DEFINITIONS:
            raise ValueError(f"FitOptions.keypoint_definition: expected one of {', '.join(DEFINITIONS)}, got "
                             f"{self.keypoint_definition!r}")
        if self.sigma_px <= 0 or self.sigma_3d <= 0 or self.loss_scale <= 0:
            raise ValueError("FitOptions: sigma_px, sigma_3d and loss_scale must be positive")
        if self.prior_sigma < 0:
            raise ValueError(f"FitOptions.prior_sigma: expected ≥ 0, got {self.prior_sigma}")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError(f"FitOptions.min_confidence: expected a value in [0, 1], got {self.min_confidence}")


@dataclass(frozen=True, kw_only=True, eq=False)
class HandFit:
    """The result of one frame's fit.

    Attributes
    ----------
    theta : (28,) float64, anatomical pose (radians, metres), within joint limits
    keypoints : (21, 3) float64, metres, world frame
    joints : (16, 3) float64, metres, world frame
    reprojection_error_px : (V,) float64, mean pixel distance (distorted image) between the model's projected
        detector keypoints (:attr:`detector_keypoints`) and the valid detections of each view (NaN for a view
        with none)
    keypoint_error_m : float, mean distance of the detector keypoints to the finite triangulated keypoints
        (NaN when there are none)
    converged : bool
    reason : str, "ok" or why the fit failed or stopped
    n_iterations : int, function evaluations
    n_observations : int, valid 2D detections used
    init : str, "previous", "palm" or "given"
    time_s : float, seconds
    detector_keypoints : (21, 3) float64 or None, metres, the fitted pose's detector keypoints (the model's
        keypoints plus the definition's offsets; equal to ``keypoints`` for the ``"model"`` definition)
    """

    theta: np.ndarray
    keypoints: np.ndarray
    joints: np.ndarray
    reprojection_error_px: np.ndarray
    keypoint_error_m: float
    converged: bool
    reason: str
    n_iterations: int
    n_observations: int = 0
    init: str = "given"
    time_s: float = 0.0
    detector_keypoints: np.ndarray | None = None

    @property
    def mean_reprojection_px(self) -> float:
        """Mean over views of :attr:`reprojection_error_px` (NaN when no view had detections)."""
        e = self.reprojection_error_px
        return float(np.nanmean(e)) if np.any(np.isfinite(e)) else float("nan")


# ----------------------------------------------------------------------------------------- projection
@dataclass(frozen=True, kw_only=True, eq=False)
class Projector:
    """Pinhole projections of a set of cameras (``M = K R``, ``m = K t``), for residuals and Jacobians."""

    M: np.ndarray  # (V, 3, 3)
    m: np.ndarray  # (V, 3)

    @classmethod
    def of(cls, cameras: Sequence[Camera]) -> Projector:
        M = np.stack([c.K @ c.R for c in cameras])
        m = np.stack([c.K @ c.t for c in cameras])
        return cls(M=M, m=m)

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(V, N, 2)`` (distortion-free) and homogeneous depth ``(V, N)`` of world points ``(N, 3)``."""
        h = np.einsum("vab,nb->vna", self.M, X) + self.m[:, None, :]
        return h[..., :2] / h[..., 2:3], h[..., 2]

    def jacobian(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(V, N, 2)`` and ``d uv / d X`` ``(V, N, 2, 3)``."""
        h = np.einsum("vab,nb->vna", self.M, X) + self.m[:, None, :]
        z = h[..., 2:3]
        uv = h[..., :2] / z
        D = (self.M[:, None, :2, :] - uv[..., :, None] * self.M[:, None, 2:3, :]) / z[..., None]
        return uv, D


def undistorted_observations(cameras: Sequence[Camera], points_2d: np.ndarray) -> np.ndarray:
    """Detections ``(V, K, 2)`` (distorted pixels, NaN allowed) moved to the ideal pinhole image of each camera.

    All views at once: fixed-point iterations ``x ← x − (d(x) − x_d)`` on normalised coordinates (mild
    lenses converge in a few steps); a view that does not reach 1e-12 falls back to the camera's Newton
    solve (:meth:`Camera.undistort_image_points`).
    """
    from hmdo_geom.camera import distort_normalized, stack_cameras

    pts = np.asarray(points_2d, dtype=np.float64)
    if not len(cameras):
        return pts.copy()
    K, dist, _, _ = stack_cameras(cameras)
    if not np.any(dist):
        return pts.copy()
    fx, s, cx = K[:, 0, 0, None], K[:, 0, 1, None], K[:, 0, 2, None]
    fy, cy = K[:, 1, 1, None], K[:, 1, 2, None]
    yd = (pts[..., 1] - cy) / fy
    xd = (pts[..., 0] - cx - s * yd) / fx
    target = np.stack([xd, yd], axis=-1)
    target = np.where(np.isfinite(target), target, 0.0)
    xy = target.copy()
    for _ in range(30):
        f = distort_normalized(xy, dist) - target
        xy -= f
        if np.max(np.abs(f)) < 1e-12:
            break
    out = np.stack([fx * xy[..., 0] + s * xy[..., 1] + cx, fy * xy[..., 1] + cy], axis=-1)
    resid = np.max(np.abs(distort_normalized(xy, dist) - target), axis=(1, 2))
    for v in np.nonzero(resid > 1e-10)[0]:
        ok = np.all(np.isfinite(pts[v]), axis=1)
        if ok.any():
            out[v, ok] = cameras[v].undistort_image_points(pts[v, ok])
    out[~np.all(np.isfinite(pts), axis=-1)] = np.nan
    return out


def reprojection_errors(cameras: Sequence[Camera], keypoints: np.ndarray, points_2d: np.ndarray,
                        valid: np.ndarray) -> np.ndarray:
    """Mean pixel error ``(V,)`` (distortion included) of ``keypoints`` (21, 3) against valid detections."""
    from hmdo_geom.camera import project_points, stack_cameras

    if not len(cameras):
        return np.zeros(0)
    uv, _ = project_points(keypoints, *stack_cameras(cameras))
    d = np.linalg.norm(uv - np.where(valid[..., None], points_2d, 0.0), axis=-1)
    n = valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sum(np.where(valid, d, 0.0), axis=1) / n, np.nan)


def keypoint_jacobian(model: HandModel, theta: np.ndarray, shape: np.ndarray | None = None,
                      offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`HandModel.keypoint_jacobian` (anatomical mode) with the per-DoF cross products vectorised.

    With ``offsets`` ((21, 3) metres, :func:`~hmdo_geom.hand.keypoint_definition.rest_offsets`), of the
    detector keypoints instead: each is rigid with its carrier bone, which the same joints move as the
    model's keypoint, so the same cross products apply to the offset point.

    Returns keypoints ``(21, 3)`` and ``J`` ``(21, 3, 28)``; equal to the model's to rounding (tested).
    """
    from hmdo_geom.hand.skeleton import right_jacobian, rodrigues, skew

    fk = model.forward(theta, shape=shape)
    X = detector_keypoints(fk.keypoints, fk.rotations, offsets, model.parents)
    J = np.empty((N_KP, 3, len(theta)))
    jp0 = fk.joints[0] - theta[3:6]
    R0 = fk.rotations[0]
    v = (X - theta[3:6] - jp0) @ R0
    J[:, :, 0:3] = -R0 @ skew(v) @ right_jacobian(theta[:3])
    J[:, :, 3:6] = np.eye(3)
    factors = rodrigues(model.axes[_DOF_JOINT, :, _DOF_AXIS] * theta[6:, None])
    W = np.empty((len(_DOF_JOINT), 3))
    pre_j, pre = -1, np.eye(3)
    for d, j in enumerate(_DOF_JOINT):
        if j != pre_j:
            pre_j, pre = j, np.eye(3)
        W[d] = fk.rotations[model.parents[j]] @ (pre @ model.axes[j, :, _DOF_AXIS[d]])
        pre = pre @ factors[d]
    mask = _moved_mask()[_DOF_JOINT]  # (22, 21)
    rel = X[None, :, :] - fk.joints[_DOF_JOINT][:, None, :]  # (22, 21, 3)
    w = W[:, None, :]
    C = np.stack([w[..., 1] * rel[..., 2] - w[..., 2] * rel[..., 1],
                  w[..., 2] * rel[..., 0] - w[..., 0] * rel[..., 2],
                  w[..., 0] * rel[..., 1] - w[..., 1] * rel[..., 0]], axis=-1) * mask[..., None]
    J[:, :, 6:] = C.transpose(1, 2, 0)
    return X, J


def _moved_mask() -> np.ndarray:
    """(16, 21) bool: keypoints moved by each joint's rotation (cached)."""
    global _MOVED
    if _MOVED is None:
        m = np.zeros((16, N_KP), dtype=bool)
        for j, ks in enumerate(keypoints_moved_by()):
            m[j, ks] = True
        _MOVED = m
    return _MOVED


_MOVED: np.ndarray | None = None
#: (22,) int64 joint and axis column of each anatomical DoF (:func:`~hmdo_geom.hand.skeleton.anatomical_dofs`)
_DOF_JOINT, _DOF_AXIS = anatomical_dofs()[:2]


# ----------------------------------------------------------------------------------------- palm init
def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``R`` (3, 3) and translation ``t`` (3,) minimising ``Σ ‖R s_i + t − t_i‖²`` (no scale)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    H = (source - cs).T @ (target - ct)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, ct - R @ cs


def palm_alignment(model: HandModel, keypoints_3d: np.ndarray, *, shape: np.ndarray | None = None,
                   min_points: int = 3, offsets: np.ndarray | None = None) -> np.ndarray | None:
    """θ with zero joint angles whose palm keypoints best match the triangulated ones (Kabsch).

    Parameters
    ----------
    keypoints_3d : (21, 3) float64, metres, NaN where not triangulated
    offsets : (21, 3) float64, metres, the detector's keypoint offsets (None: the model's keypoints)

    Returns
    -------
    (28,) float64 θ, or None when fewer than ``min_points`` palm keypoints are finite
    """
    idx = np.array([k for k in PALM_KEYPOINTS if np.all(np.isfinite(keypoints_3d[k]))], dtype=np.int64)
    if len(idx) < max(3, min_points):
        return None
    theta = model.zero_pose()
    rest = model.keypoints(theta, shape=shape)
    if offsets is not None:
        rest = rest + offsets  # at the zero pose every carrier frame is the identity
    R, c = kabsch(rest[idx], keypoints_3d[idx])
    # θ[:3] rotates about the shaped rest wrist j0: X = R (x − j0) + j0 + θ[3:6]
    j0 = model.shaped_rest(shape)[0][0]
    theta[:3] = matrix_to_rotvec(R)
    theta[3:6] = c + R @ j0 - j0
    return theta


# ----------------------------------------------------------------------------------------- the fit
class _Problem:
    """Residuals and analytic Jacobian of one frame (a cache keeps FK + Jacobian shared by both)."""

    def __init__(self, model: HandModel, proj: Projector, obs: np.ndarray, w2d: np.ndarray, kp3d: np.ndarray,
                 w3d: np.ndarray, prior: np.ndarray | None, prior_w: np.ndarray | None, shape, free: np.ndarray,
                 theta_full: np.ndarray, offsets: np.ndarray | None = None) -> None:
        self.model, self.proj, self.shape, self.offsets = model, proj, shape, offsets
        self.vi, self.ki = np.nonzero(w2d > 0)
        self.obs = obs[self.vi, self.ki]
        self.w2 = w2d[self.vi, self.ki]
        self.k3 = np.nonzero(w3d > 0)[0]
        self.kp3d, self.w3 = kp3d[self.k3], w3d[self.k3]
        self.prior, self.prior_w = prior, prior_w
        self.free = free  # indices of θ optimised; others held at theta_full
        self.theta_full = theta_full.copy()
        self._key: bytes | None = None
        # residual groups: one per 2D detection (u, v; robust), one per 3D keypoint (x, y, z), one per prior term
        n2, n3 = len(self.vi), len(self.k3)
        n_prior = 0 if prior is None else int(np.sum(prior_w[free] > 0))
        self.groups = np.concatenate([np.repeat(np.arange(n2), 2), n2 + np.repeat(np.arange(n3), 3),
                                      n2 + n3 + np.arange(n_prior)]).astype(np.int64)
        self.robust = np.concatenate([np.ones(n2, bool), np.zeros(n3 + n_prior, bool)])

    def full(self, x: np.ndarray) -> np.ndarray:
        th = self.theta_full.copy()
        th[self.free] = x
        return th

    def _eval(self, x: np.ndarray) -> None:
        key = x.tobytes()
        if key == self._key:
            return
        th = self.full(x)
        X, J = keypoint_jacobian(self.model, th, shape=self.shape, offsets=self.offsets)
        J = J[:, :, self.free]
        uv, D = self.proj.jacobian(X)
        r2 = (uv[self.vi, self.ki] - self.obs) * self.w2[:, None]
        J2 = np.einsum("nab,nbp->nap", D[self.vi, self.ki], J[self.ki]) * self.w2[:, None, None]
        r3 = (X[self.k3] - self.kp3d) * self.w3[:, None]
        J3 = J[self.k3] * self.w3[:, None, None]
        rs, Js = [r2.reshape(-1), r3.reshape(-1)], [J2.reshape(-1, len(x)), J3.reshape(-1, len(x))]
        if self.prior is not None:
            pf = self.prior_w[self.free] > 0
            rs.append((x - self.prior[self.free])[pf] * self.prior_w[self.free][pf])
            Jp = np.zeros((int(pf.sum()), len(x)))
            Jp[np.arange(int(pf.sum())), np.nonzero(pf)[0]] = self.prior_w[self.free][pf]
            Js.append(Jp)
        self._r, self._J, self._key = np.concatenate(rs), np.vstack(Js), key

    def fun(self, x: np.ndarray) -> np.ndarray:
        self._eval(x)
        return self._r

    def jac(self, x: np.ndarray) -> np.ndarray:
        self._eval(x)
        return self._J


@dataclass(frozen=True, kw_only=True, eq=False)
class _Solution:
    x: np.ndarray
    cost: float
    nfev: int
    converged: bool
    message: str


def robust_weights(norm: np.ndarray, loss: RobustLoss, c: float) -> tuple[np.ndarray, np.ndarray]:
    """IRLS weights ``w(s)`` and costs ``ρ(s)`` of residual norms ``s`` (in sigma units).

    Parameters
    ----------
    norm : (G,) float64, residual norm of each group, in sigma units (non-negative)
    loss : the robust loss
    c : float, the loss scale, in sigma units

    Returns
    -------
    w : (G,) float64, IRLS weight of each group (1 for the linear loss)
    rho : (G,) float64, robust cost of each group (``s²`` for the linear loss)
    """
    s2 = norm * norm
    if loss is RobustLoss.LINEAR:
        return np.ones_like(norm), s2
    if loss is RobustLoss.HUBER:
        big = norm > c
        return np.where(big, c / np.maximum(norm, 1e-300), 1.0), np.where(big, 2 * c * norm - c * c, s2)
    if loss is RobustLoss.SOFT_L1:
        q = np.sqrt(1 + s2 / (c * c))
        return 1.0 / q, 2 * c * c * (q - 1)
    return 1.0 / (1 + s2 / (c * c)), c * c * np.log1p(s2 / (c * c))  # Cauchy


def _solve(problem: _Problem, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, o: FitOptions) -> _Solution:
    """Bounded Levenberg–Marquardt with IRLS for the robust loss (grouped residual norms, active-set bounds).

    Small dense normal equations (P ≤ 28) are built with ``einsum`` (no threaded BLAS: a shared machine
    makes LAPACK's threaded SVD of the tall Jacobian 20–50× slower than the whole fit).
    """
    loss = RobustLoss(o.loss)
    groups, robust = problem.groups, problem.robust
    n_groups = int(groups.max()) + 1 if len(groups) else 0

    def evaluate(x):
        r = problem.fun(x)
        norm = np.sqrt(np.bincount(groups, weights=r * r, minlength=n_groups))
        w, rho = robust_weights(norm, loss, o.loss_scale)
        w = np.where(robust, w, 1.0)
        rho = np.where(robust, rho, norm * norm)
        return r, w[groups], float(rho.sum())

    x = np.clip(x0, lo, hi)
    r, w, cost = evaluate(x)
    nfev, lam, converged, message = 1, 1e-3, False, "maximum evaluations reached"
    while nfev < o.max_iterations:
        J = problem.jac(x)
        Jw = J * w[:, None]
        A = np.einsum("ip,iq->pq", Jw, J)
        g = np.einsum("ip,i->p", Jw, r)
        free = ~(((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0)))
        if not free.any() or np.max(np.abs(g[free])) < o.tolerance * max(cost, 1e-12):
            converged, message = True, "gradient below tolerance"
            break
        Af, gf = A[np.ix_(free, free)], g[free]
        d = np.maximum(np.diag(Af), 1e-9)
        accepted = False
        while nfev < o.max_iterations:
            try:
                step = np.linalg.solve(Af + lam * np.diag(d), -gf)
            except np.linalg.LinAlgError:
                lam *= 10
                if lam > 1e10:
                    message = "singular normal equations"
                    break
                continue
            x_new = x.copy()
            x_new[free] += step
            x_new = np.clip(x_new, lo, hi)
            r_new, w_new, cost_new = evaluate(x_new)
            nfev += 1
            if np.isfinite(cost_new) and cost_new <= cost:
                rel = (cost - cost_new) / max(cost, 1e-300)
                dx = np.max(np.abs(x_new - x))
                x, r, w, cost = x_new, r_new, w_new, cost_new
                lam = max(lam / 3.0, 1e-9)
                accepted = True
                if rel < o.tolerance or dx < o.tolerance * 1e-2:
                    converged, message = True, "cost change below tolerance"
                break
            lam *= 4.0
            if lam > 1e10:
                converged, message = True, "no further decrease"
                break
        if converged or not accepted:
            break
    return _Solution(x=x, cost=cost, nfev=nfev, converged=converged, message=message)


def _failed(model: HandModel, theta: np.ndarray, n_views: int, reason: str, n_obs: int, init: str, t0: float,
            shape, offsets=None) -> HandFit:
    fk = model.forward(theta, shape=shape)
    return HandFit(theta=theta, keypoints=fk.keypoints, joints=fk.joints,
                   detector_keypoints=detector_keypoints(fk.keypoints, fk.rotations, offsets, model.parents),
                   reprojection_error_px=np.full(n_views, np.nan), keypoint_error_m=float("nan"), converged=False,
                   reason=reason, n_iterations=0, n_observations=n_obs, init=init, time_s=time.perf_counter() - t0)


def fit_hand(model: HandModel, cameras: Sequence[Camera], points_2d: np.ndarray, confidence: np.ndarray,
             keypoints_3d: np.ndarray | None = None, *, theta0: np.ndarray | None = None,
             shape: np.ndarray | None = None, view_mask: np.ndarray | None = None,
             options: FitOptions | None = None) -> HandFit:
    """Fit the hand pose θ of one frame to multi-view 2D keypoints and triangulated 3D keypoints (Eq. 2–3).

    Parameters
    ----------
    model : HandModel (its side must match the detections)
    cameras : V cameras, in the order of the detections
    points_2d : (V, 21, 2) float64, pixels (OpenCV convention, distorted image), NaN where missing
    confidence : (V, 21) float64 in [0, 1]
    keypoints_3d : (21, 3) float64, metres, triangulated keypoints (NaN where triangulation failed), optional
    theta0 : (28,) float64, warm start (the previous frame); None: palm alignment to ``keypoints_3d``
    shape : (16,) float64, the subject's shape (:mod:`.personalise`), None for the model's own
    view_mask : (V, 21) bool, optional, detections allowed (e.g. the triangulation's inlier views)
    options : FitOptions

    Returns
    -------
    HandFit; a failed fit (too few observations, no palm for the initialisation, non-finite input) is a
    result with ``converged=False`` and its reason, never an exception.
    """
    t0 = time.perf_counter()
    o = options or FitOptions()
    V = len(cameras)
    pts = np.asarray(points_2d, dtype=np.float64)
    conf = np.asarray(confidence, dtype=np.float64)
    if pts.shape != (V, N_KP, 2) or conf.shape != (V, N_KP):
        raise ValueError(f"fit_hand: expected points_2d ({V}, 21, 2) and confidence ({V}, 21) for {V} cameras, "
                         f"got {pts.shape} and {conf.shape}")
    kp3d = np.full((N_KP, 3), np.nan) if keypoints_3d is None else np.asarray(keypoints_3d, dtype=np.float64)
    if kp3d.shape != (N_KP, 3):
        raise ValueError(f"fit_hand: keypoints_3d: expected shape (21, 3), got {kp3d.shape}")
    valid = np.all(np.isfinite(pts), axis=2) & np.isfinite(conf) & (conf >= o.min_confidence)
    if view_mask is not None:
        valid &= np.asarray(view_mask, dtype=bool)
    has3d = np.all(np.isfinite(kp3d), axis=1)
    n_obs = int(valid.sum())
    lo, hi = model.limits()

    init = "given"
    if theta0 is not None:
        theta0 = np.asarray(theta0, dtype=np.float64)
        if theta0.shape != lo.shape:
            raise ValueError(f"fit_hand: theta0: expected shape {lo.shape}, got {theta0.shape}")
        if not np.all(np.isfinite(theta0)):
            theta0 = None
        else:
            init = "previous"
    if n_obs + int(has3d.sum()) < o.min_observations:
        th = model.clamp(theta0) if theta0 is not None else model.zero_pose()
        return _failed(model, th, V, f"too few observations ({n_obs} 2D detections, {int(has3d.sum())} 3D "
                                     f"keypoints; need {o.min_observations})", n_obs, init, t0, shape)
    proj = Projector.of(cameras)
    obs = undistorted_observations(cameras, np.where(valid[..., None], pts, np.nan))
    w2d = np.where(valid, (np.sqrt(np.clip(conf, 0, 1)) if o.confidence_weighting else 1.0) / o.sigma_px, 0.0)
    w3d = np.where(has3d, 1.0 / o.sigma_3d, 0.0)
    n_iter = 0
    offsets = rest_offsets(load_definition(o.keypoint_definition), model.side, model.shaped_rest(shape)[0])
    if theta0 is None:
        th = palm_alignment(model, kp3d, shape=shape, min_points=o.min_palm_points, offsets=offsets)
        if th is None:
            return _failed(model, model.zero_pose(), V, f"palm alignment: only {int(has3d[list(PALM_KEYPOINTS)].sum())}"
                           " palm keypoints triangulated", n_obs, "palm", t0, shape, offsets)
        init = "palm"
        # the global pose first (palm only, rigid), then everything
        glob = np.arange(6)
        pw = np.zeros(N_KP)
        pw[list(PALM_KEYPOINTS)] = 1.0
        pr = _Problem(model, proj, obs, w2d * pw[None], kp3d, w3d * pw, None, None, shape, glob, th, offsets)
        res = _solve(pr, th[glob], lo[glob], hi[glob], o)
        th = pr.full(res.x)
        n_iter += int(res.nfev)
        prior = None
    else:
        th = model.clamp(theta0)
        prior = th.copy()
    prior_w = None
    if prior is not None and o.prior_sigma > 0:
        prior_w = np.zeros_like(th)
        prior_w[6:] = 1.0 / o.prior_sigma
    free = np.arange(len(th))
    pr = _Problem(model, proj, obs, w2d, kp3d, w3d, prior, prior_w, shape, free, th, offsets)
    res = _solve(pr, th, lo, hi, o)
    n_iter += int(res.nfev)
    theta = np.clip(res.x, lo, hi)
    if not np.all(np.isfinite(theta)):
        return _failed(model, model.clamp(theta0) if theta0 is not None else model.zero_pose(), V,
                       "solver returned a non-finite pose", n_obs, init, t0, shape, offsets)
    fk = model.forward(theta, shape=shape)
    det = detector_keypoints(fk.keypoints, fk.rotations, offsets, model.parents)
    rep = reprojection_errors(cameras, det, pts, valid)
    kerr = float(np.mean(np.linalg.norm(det[has3d] - kp3d[has3d], axis=1))) if has3d.any() else float("nan")
    converged = bool(res.converged)
    reason = "ok" if converged else f"stopped after {res.nfev} evaluations ({res.message})"
    return HandFit(theta=theta, keypoints=fk.keypoints, joints=fk.joints, reprojection_error_px=rep,
                   keypoint_error_m=kerr, converged=converged, reason=reason, n_iterations=n_iter,
                   n_observations=n_obs, init=init, time_s=time.perf_counter() - t0, detector_keypoints=det)


__all__ = ["FitOptions", "HandFit", "PALM_KEYPOINTS", "Projector", "RobustLoss", "fit_hand", "kabsch",
           "palm_alignment", "reprojection_errors", "robust_weights", "undistorted_observations"]
