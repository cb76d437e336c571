"""Shape personalisation (§4.1): the subject's hand shape from a few frames of a calibration motion.

The paper pre-optimises the hand model's shape parameters with the multi-view system, then tracks with
the shape fixed. Here the shape is the model's ``[s, l_1 … l_15]`` (a global scale and one length scale
per finger bone, :meth:`HandModel.shaped_rest`). Given F frames of detections and triangulated
keypoints, the shape and the F poses are solved jointly:

    argmin_{shape, θ_1..θ_F}  Σ_f E_fit(θ_f; shape)  +  ‖(shape − 1) / σ_shape‖²

with ``E_fit`` the per-frame objective of :func:`~hmdo_geom.hand.fit.fit_hand` (robust 2D reprojection
plus 3D keypoint terms, joint limits as bounds). The poses start from per-frame fits with the initial
shape; the Jacobian is analytic in θ and by central differences in the shape (16 columns). The result
is written with its provenance (:func:`save_shape`) and reused for tracking (``--shape subject.json``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.fileio import read_json, write_json
from hmdo_geom.hand.fit import FitOptions, Projector, RobustLoss, fit_hand, robust_weights, undistorted_observations
from hmdo_geom.hand.model import HandModel

logger = logging.getLogger(__name__)

N_SHAPE = 16
SHAPE_SCHEMA_VERSION = 1


@dataclass(frozen=True, kw_only=True)
class PersonaliseOptions:
    """Options of :func:`personalise_shape`.

    Attributes
    ----------
    fit : FitOptions of the per-frame terms
    shape_sigma : float, prior std of each scale around 1 (0.1: ±10 %)
    bounds : (lo, hi) of every scale
    max_frames : int, the frames used (evenly spread over those given)
    iterations : int, Gauss–Newton iterations of the joint solve
    fd_step : float, central-difference step of the shape Jacobian
    """

    fit: FitOptions = field(default_factory=FitOptions)
    shape_sigma: float = 0.1
    bounds: tuple[float, float] = (0.6, 1.6)
    max_frames: int = 12
    iterations: int = 15
    fd_step: float = 1e-5

    def __post_init__(self) -> None:
        if self.shape_sigma <= 0 or self.max_frames < 1 or self.iterations < 1:
            raise ValueError("PersonaliseOptions: shape_sigma, max_frames and iterations must be positive")
        if not 0 < self.bounds[0] < 1 < self.bounds[1]:
            raise ValueError(f"PersonaliseOptions.bounds: expected 0 < lo < 1 < hi, got {self.bounds}")


@dataclass(frozen=True, kw_only=True, eq=False)
class ShapeResult:
    """A personalised shape.

    Attributes
    ----------
    shape : (16,) float64, ``[s, l_1..l_15]``
    thetas : (F, 28) float64, the poses of the frames used
    frames_used : list of int, indices into the frames given
    reprojection_px : float, mean reprojection error over the frames used, after the solve
    reprojection_px_initial : float, the same with the initial shape
    keypoint_error_m : float, mean distance of the model's keypoints to the triangulated ones, after
    iterations : int
    converged : bool
    reason : str
    """

    shape: np.ndarray
    thetas: np.ndarray
    frames_used: list
    reprojection_px: float
    reprojection_px_initial: float
    keypoint_error_m: float
    iterations: int
    converged: bool
    reason: str


def _frame_residuals(model, proj, obs, w2d, kp3d, w3d, theta, shape, jac: bool):
    """Residuals (and the θ Jacobian) of one frame, grouped: 2D detections (robust) then 3D keypoints."""
    if jac:
        X, J = model.keypoint_jacobian(theta, shape=shape)
    else:
        X, J = model.keypoints(theta, shape=shape), None
    vi, ki = np.nonzero(w2d > 0)
    k3 = np.nonzero(w3d > 0)[0]
    if jac:
        uv, D = proj.jacobian(X)
    else:
        uv, _ = proj.project(X)
    r2 = (uv[vi, ki] - obs[vi, ki]) * w2d[vi, ki, None]
    r3 = (X[k3] - kp3d[k3]) * w3d[k3, None]
    r = np.concatenate([r2.reshape(-1), r3.reshape(-1)])
    if not jac:
        return r, None
    J2 = np.einsum("nab,nbp->nap", D[vi, ki], J[ki]) * w2d[vi, ki, None, None]
    J3 = J[k3] * w3d[k3, None, None]
    return r, np.vstack([J2.reshape(-1, J.shape[2]), J3.reshape(-1, J.shape[2])])


def personalise_shape(model: HandModel, frames: Sequence[tuple[Sequence[Camera], np.ndarray, np.ndarray, np.ndarray]],
                      options: PersonaliseOptions | None = None, *, shape0: np.ndarray | None = None) -> ShapeResult:
    """Estimate the subject's shape from frames of ``(cameras, points_2d (V,21,2), confidence (V,21), kp3d (21,3))``.

    Parameters
    ----------
    model : HandModel
    frames : per frame the cameras, the 2D detections (pixels, NaN where missing), their confidences and
        the triangulated keypoints (metres, NaN where missing)
    options : PersonaliseOptions
    shape0 : (16,) float64, initial shape (default: ones)

    Returns
    -------
    ShapeResult; when no frame can be fitted, the initial shape with ``converged=False`` and the reason.
    """
    o = options or PersonaliseOptions()
    fo = o.fit
    shape = np.ones(N_SHAPE) if shape0 is None else np.asarray(shape0, dtype=np.float64).copy()
    if shape.shape != (N_SHAPE,):
        raise ValueError(f"personalise_shape: shape0: expected shape (16,), got {shape.shape}")
    if not frames:
        raise ValueError("personalise_shape: frames: expected at least one frame, got none")
    data, thetas, used = _fit_frames(model, frames, o, shape)
    if not data:
        return ShapeResult(shape=shape, thetas=np.zeros((0, model.n_params())), frames_used=[],
                           reprojection_px=float("nan"), reprojection_px_initial=float("nan"),
                           keypoint_error_m=float("nan"), iterations=0, converged=False,
                           reason="no frame could be fitted")
    th = np.array(thetas)
    lo_t, hi_t = model.limits()
    loss = RobustLoss(fo.loss)
    e0 = _reprojection_px(model, data, th, shape)
    cost = _total_cost(model, data, th, shape, o, loss)
    lam, converged, reason, it = 1e-3, False, "maximum iterations reached", 0
    for _ in range(o.iterations):
        it += 1
        system = _normal_equations(model, data, th, shape, o, loss)
        improved = False
        for _ in range(12):
            ds, dth = _schur_step(*system, lam)
            s_new = np.clip(shape + ds, *o.bounds)
            th_new = np.clip(th + dth, lo_t, hi_t)
            c_new = _total_cost(model, data, th_new, s_new, o, loss)
            if c_new < cost:
                rel = (cost - c_new) / max(cost, 1e-300)
                shape, th, cost = s_new, th_new, c_new
                lam = max(lam / 3, 1e-9)
                improved = True
                if rel < 1e-7:
                    converged, reason = True, "ok"
                break
            lam *= 4
        if not improved:
            converged, reason = True, "ok"
            break
        if converged:
            break
    kerr = []
    for d, t in zip(data, th, strict=True):
        has = d.w3d > 0
        kerr.append(np.linalg.norm(model.keypoints(t, shape=shape)[has] - d.kp3d[has], axis=1))
    return ShapeResult(shape=shape, thetas=th, frames_used=used,
                       reprojection_px=_reprojection_px(model, data, th, shape),
                       reprojection_px_initial=e0, keypoint_error_m=float(np.mean(np.concatenate(kerr))),
                       iterations=it, converged=converged, reason=reason)


@dataclass(frozen=True, kw_only=True, eq=False)
class _FrameData:
    """One fitted frame's observations, as the joint solve weighs them.

    Attributes
    ----------
    proj : Projector of the frame's cameras
    obs : (V, 21, 2) float64, undistorted normalised observations (NaN where invalid)
    w2d : (V, 21) float64, 1/px weights of the 2D residuals (0: unused)
    kp3d : (21, 3) float64, metres, triangulated keypoints (0 where missing)
    w3d : (21,) float64, 1/m weights of the 3D residuals (0: missing)
    cams : sequence of Camera
    pts : (V, 21, 2) float64, pixels, the detections
    valid : (V, 21) bool, detections used
    """

    proj: Projector
    obs: np.ndarray
    w2d: np.ndarray
    kp3d: np.ndarray
    w3d: np.ndarray
    cams: Sequence[Camera]
    pts: np.ndarray
    valid: np.ndarray


def _fit_frames(model: HandModel, frames: Sequence, o: PersonaliseOptions,
                shape: np.ndarray) -> tuple[list[_FrameData], list[np.ndarray], list[int]]:
    """Fit the pose of up to ``o.max_frames`` frames spread over ``frames`` with ``shape`` (16,).

    Returns
    -------
    (the fitted frames' data, their poses θ (P,) each, their indices into ``frames``); a frame whose fit
    fails is skipped (logged)
    """
    fo = o.fit
    pick = np.unique(np.round(np.linspace(0, len(frames) - 1, min(o.max_frames, len(frames)))).astype(int))
    data, thetas, used = [], [], []
    for i in pick:
        cams, pts, conf, kp3d = frames[int(i)]
        pts, conf, kp3d = (np.asarray(a, dtype=np.float64) for a in (pts, conf, kp3d))
        fit = fit_hand(model, cams, pts, conf, kp3d, shape=shape, options=fo)
        if not np.isfinite(fit.mean_reprojection_px) or fit.n_iterations == 0:
            logger.info("personalise: frame %d skipped (%s)", int(i), fit.reason)
            continue
        valid = np.all(np.isfinite(pts), axis=2) & (conf >= fo.min_confidence)
        w2d = np.where(valid, (np.sqrt(np.clip(conf, 0, 1)) if fo.confidence_weighting else 1.0) / fo.sigma_px, 0.0)
        has3d = np.all(np.isfinite(kp3d), axis=1)
        data.append(_FrameData(proj=Projector.of(cams),
                               obs=undistorted_observations(cams, np.where(valid[..., None], pts, np.nan)),
                               w2d=w2d, kp3d=np.where(has3d[:, None], kp3d, 0.0),
                               w3d=np.where(has3d, 1.0 / fo.sigma_3d, 0.0), cams=cams, pts=pts, valid=valid))
        thetas.append(fit.theta)
        used.append(int(i))
    return data, thetas, used


def _reprojection_px(model: HandModel, data: list[_FrameData], th: np.ndarray, shape: np.ndarray) -> float:
    """Mean reprojection error (pixels) of the valid detections for poses ``th`` (F, P) and ``shape`` (16,)."""
    e = []
    for d, t in zip(data, th, strict=True):
        X = model.keypoints(t, shape=shape)
        for v, cam in enumerate(d.cams):
            if d.valid[v].any():
                e.append(np.linalg.norm(cam.project(X[d.valid[v]])[0] - d.pts[v, d.valid[v]], axis=1))
    return float(np.mean(np.concatenate(e)))


def _total_cost(model: HandModel, data: list[_FrameData], th: np.ndarray, shape: np.ndarray, o: PersonaliseOptions,
                loss: RobustLoss) -> float:
    """The joint objective: the shape prior plus, per frame, the robust 2D and squared 3D residuals."""
    fo = o.fit
    cost = float(np.sum(((shape - 1.0) / o.shape_sigma) ** 2))
    for d, t in zip(data, th, strict=True):
        r, _ = _frame_residuals(model, d.proj, d.obs, d.w2d, d.kp3d, d.w3d, t, shape, False)
        n2 = int((d.w2d > 0).sum())
        nrm = np.linalg.norm(r[:2 * n2].reshape(-1, 2), axis=1)
        cost += float(robust_weights(nrm, loss, fo.loss_scale)[1].sum() + np.sum(r[2 * n2:] ** 2))
    return cost


def _normal_equations(model: HandModel, data: list[_FrameData], th: np.ndarray, shape: np.ndarray,
                      o: PersonaliseOptions, loss: RobustLoss):
    """The IRLS normal equations of [shape (16), θ_1 … θ_F]: a bordered block-diagonal system.

    Returns
    -------
    (Ass (16, 16), gs (16,), Att (F, P, P), Ats (F, P, 16), gt (F, P)); the shape Jacobian by central
    differences of step ``o.fd_step``
    """
    fo = o.fit
    F, P = th.shape
    Ass = np.diag(np.full(N_SHAPE, 1.0 / o.shape_sigma ** 2))
    gs = (shape - 1.0) / o.shape_sigma ** 2
    Att, Ats, gt = np.zeros((F, P, P)), np.zeros((F, P, N_SHAPE)), np.zeros((F, P))
    for f, d in enumerate(data):
        r, Jt = _frame_residuals(model, d.proj, d.obs, d.w2d, d.kp3d, d.w3d, th[f], shape, True)
        Js = np.empty((len(r), N_SHAPE))
        for q in range(N_SHAPE):
            dq = np.zeros(N_SHAPE)
            dq[q] = o.fd_step
            rp, _ = _frame_residuals(model, d.proj, d.obs, d.w2d, d.kp3d, d.w3d, th[f], shape + dq, False)
            rm, _ = _frame_residuals(model, d.proj, d.obs, d.w2d, d.kp3d, d.w3d, th[f], shape - dq, False)
            Js[:, q] = (rp - rm) / (2 * o.fd_step)
        n2 = int((d.w2d > 0).sum())
        w = np.ones(len(r))
        nrm = np.linalg.norm(r[:2 * n2].reshape(-1, 2), axis=1)
        w[:2 * n2] = np.repeat(robust_weights(nrm, loss, fo.loss_scale)[0], 2)
        Att[f] = np.einsum("ip,iq->pq", Jt * w[:, None], Jt)
        Ats[f] = np.einsum("ip,iq->pq", Jt * w[:, None], Js)
        Ass += np.einsum("ip,iq->pq", Js * w[:, None], Js)
        gt[f] = np.einsum("ip,i->p", Jt * w[:, None], r)
        gs += np.einsum("ip,i->p", Js * w[:, None], r)
    return Ass, gs, Att, Ats, gt


def _schur_step(Ass: np.ndarray, gs: np.ndarray, Att: np.ndarray, Ats: np.ndarray, gt: np.ndarray,
                lam: float) -> tuple[np.ndarray, np.ndarray]:
    """The damped step (ds (16,), dθ (F, P)) of the bordered system, by the Schur complement on the shape block."""
    F = len(Att)
    S, b = Ass + lam * np.diag(np.diag(Ass)), -gs.copy()
    inv = []
    for f in range(F):
        Af = Att[f] + lam * np.diag(np.maximum(np.diag(Att[f]), 1e-9))
        Ai = np.linalg.inv(Af)
        inv.append(Ai)
        S -= Ats[f].T @ Ai @ Ats[f]
        b += Ats[f].T @ Ai @ gt[f]
    ds = np.linalg.solve(S, b)
    dth = np.stack([-inv[f] @ (gt[f] + Ats[f] @ ds) for f in range(F)])
    return ds, dth


def save_shape(path: str | os.PathLike, result: ShapeResult, *, side: str, provenance: dict | None = None,
               options: PersonaliseOptions | None = None) -> Path:
    """Write a subject's shape as JSON (atomic): ``{"schema_version", "side", "shape", metrics, provenance}``."""
    doc = {"schema_version": SHAPE_SCHEMA_VERSION, "kind": "hmdo hand shape", "side": side,
           "parameterisation": "[global scale, 15 bone length scales] (hmdo_geom.hand.model.shaped_rest)",
           "shape": result.shape, "frames_used": result.frames_used, "reprojection_px": result.reprojection_px,
           "reprojection_px_initial": result.reprojection_px_initial,
           "keypoint_error_mm": result.keypoint_error_m * 1e3, "iterations": result.iterations,
           "converged": result.converged, "reason": result.reason,
           "options": asdict(options) if options is not None else None, "provenance": provenance or {}}
    return write_json(Path(path), doc)


def load_shape(path: str | os.PathLike) -> tuple[np.ndarray, str | None]:
    """Read a shape written by :func:`save_shape` (or an ``.npz`` with a ``shape`` array): ``(shape (16,), side)``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such shape file")
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            if "shape" not in z.files:
                raise ValueError(f"{path}: shape: missing array")
            shape, side = np.asarray(z["shape"], dtype=np.float64), (str(z["side"]) if "side" in z.files else None)
    else:
        doc = read_json(path)
        if not isinstance(doc, dict) or "shape" not in doc:
            raise ValueError(f"{path}: shape: missing field (expected a file written by `hmdo hand personalise`)")
        shape, side = np.asarray(doc["shape"], dtype=np.float64), doc.get("side")
    if shape.shape != (N_SHAPE,) or not np.all(np.isfinite(shape)) or np.any(shape <= 0):
        raise ValueError(f"{path}: shape: expected 16 positive scales, got shape {shape.shape}")
    return shape, side


__all__ = ["PersonaliseOptions", "ShapeResult", "load_shape", "personalise_shape", "save_shape"]
