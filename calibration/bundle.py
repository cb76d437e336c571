"""One global bundle adjustment of a rig on board corners, with the rig model.

Unknowns: ``cam_from_rig`` of every camera but the root (cameras rigid in the rig, shared by all
frames), ``rig_from_board`` per frame, and per-camera intrinsics (fx, fy, cx, cy, k1, k2, p1, p2, k3)
refined or fixed by option. Residuals: detected minus projected board corners, pixels (OpenCV origin).

Solver: Levenberg–Marquardt on the sparse normal equations (SuperLU: a 10-camera × 100-frame rig
has ~750 unknowns), Huber-weighted by IRLS, with a sparse Jacobian from grouped central differences —
each residual depends on one camera block and one frame block, so a Jacobian costs 2 × (6 + 6 + 9)
residual evaluations whatever the rig size. Outliers above max(outlier_px, 4 × RMS) are dropped and
the problem re-solved. By default the Huber threshold follows the data: after a first solve at 1 px it is
set to ``huber_sigmas`` robust standard deviations of the residuals (median-based), re-estimated each
round — sub-pixel corner detectors have heavy tails (grazing or blurred views), and a threshold near the
noise level keeps them from pulling the principal points, which the rig's rotations follow.

The same model in pycolmap's bundle adjustment (the board as the world, its corners as constant 3D
points, a rig pose per frame, ``refine_sensor_from_rig``) is :mod:`calibration.colmap_ba`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from calibration.boards import Board
from calibration.bundle_types import (
    BundleBackend,
    BundleOptions,
    BundleResult,
    Observations,
    Pose,
    robust_sigma_px,
)
from calibration.colmap_ba import bundle_adjust_colmap
from hmdo_geom.camera import Camera, distort_normalized
from hmdo_geom.rig import Rig

log = logging.getLogger(__name__)

_NI = 9  # fx fy cx cy k1 k2 p1 p2 k3


def _rotvecs_to_matrices(rv: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors to (N, 3, 3) matrices (Rodrigues, vectorised)."""
    th = np.linalg.norm(rv, axis=1)
    small = th < 1e-12
    k = rv / np.where(small, 1.0, th)[:, None]
    K = np.zeros((len(rv), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    R = np.eye(3)[None] + s * K + (1 - c) * (K @ K)
    R[small] = np.eye(3)
    return R


def _rotvec(R: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(R, np.float64))[0].reshape(3)


def _intr_vec(cam: Camera) -> np.ndarray:
    d = np.zeros(5)
    d[: min(5, cam.dist.size)] = cam.dist[:5]
    return np.array([cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], *d])


class _Problem:
    def __init__(self, cams: list[Camera], root: int, frames: list[int], obs: Observations, board: Board,
                 o: BundleOptions):
        self.cams, self.root, self.frames, self.obs, self.o = cams, root, frames, obs, o
        self.P = board.corner_points()
        self.nc, self.nf = len(cams), len(frames)
        self.fidx = np.searchsorted(np.asarray(frames), obs.frame)
        self.intr0 = np.stack([_intr_vec(c) for c in cams])
        self.free_intr = np.ones(_NI, bool)
        if o.fix_k3:
            self.free_intr[8] = False
        self.ni = int(self.free_intr.sum()) if o.refine_intrinsics else 0

    # layout: [cams (nc × 6, root's block unused but kept fixed)] [frames nf × 6] [intr nc × ni]
    def split(self, x: np.ndarray):
        nc, nf = self.nc, self.nf
        cam = x[: 6 * nc].reshape(nc, 6).copy()
        if not self.o.fix_extrinsics:
            cam[self.root] = 0.0
        fr = x[6 * nc: 6 * (nc + nf)].reshape(nf, 6)
        intr = self.intr0.copy()
        if self.ni:
            intr[:, self.free_intr] = x[6 * (nc + nf):].reshape(nc, self.ni)
        return cam, fr, intr

    def residuals(self, x: np.ndarray) -> np.ndarray:
        cam, fr, intr = self.split(x)
        Rc, Rf = _rotvecs_to_matrices(cam[:, :3]), _rotvecs_to_matrices(fr[:, :3])
        c, f = self.obs.cam, self.fidx
        X = np.einsum("nij,nj->ni", Rf[f], self.P[self.obs.point]) + fr[f, 3:]
        X = np.einsum("nij,nj->ni", Rc[c], X) + cam[c, 3:]
        xy = X[:, :2] / X[:, 2:3]
        p = intr[c]
        xyd = np.empty_like(xy)
        for ci in range(self.nc):  # distortion per camera (few cameras, vectorised over points)
            m = c == ci
            if np.any(m):
                xyd[m] = distort_normalized(xy[m], intr[ci, 4:9])
        u = p[:, 0] * xyd[:, 0] + p[:, 2]
        v = p[:, 1] * xyd[:, 1] + p[:, 3]
        return (np.stack([u, v], axis=1) - self.obs.uv).ravel()

    def jacobian(self, x: np.ndarray) -> tuple[np.ndarray, object]:
        """Residuals (2M,) and the sparse Jacobian (2M, n) by grouped central differences.

        Parameter k of every camera block is perturbed at once (each residual depends on one camera),
        likewise for frames and intrinsics: 2 × (6 + 6 + ni) evaluations in all.
        """
        from scipy.sparse import coo_matrix

        r0 = self.residuals(x)
        m2 = len(r0)
        rows = np.arange(m2)
        cam_r = np.repeat(self.obs.cam, 2)
        fr_r = np.repeat(self.fidx, 2)
        cols, vals, rr = [], [], []
        base_f = 6 * self.nc
        base_i = 6 * (self.nc + self.nf)
        groups = [] if self.o.fix_extrinsics else [
            (np.arange(self.nc) * 6 + k, cam_r, cam_r * 6 + k, cam_r != self.root) for k in range(6)]
        groups += [(base_f + np.arange(self.nf) * 6 + k, fr_r, base_f + fr_r * 6 + k, None) for k in range(6)]
        groups += [(base_i + np.arange(self.nc) * self.ni + k, cam_r, base_i + cam_r * self.ni + k, None)
                   for k in range(self.ni)]
        for idx, block_of_row, col_of_row, mask in groups:
            h = 1e-6 * np.maximum(1.0, np.abs(x[idx]))
            xp, xm = x.copy(), x.copy()
            xp[idx] += h
            xm[idx] -= h
            d = (self.residuals(xp) - self.residuals(xm)) / (2 * h[block_of_row])
            keep = np.ones(m2, bool) if mask is None else mask
            rr.append(rows[keep])
            cols.append(col_of_row[keep])
            vals.append(d[keep])
        n = base_i + self.nc * self.ni
        J = coo_matrix((np.concatenate(vals), (np.concatenate(rr), np.concatenate(cols))), shape=(m2, n)).tocsr()
        return r0, J


def _levenberg_marquardt(prob: _Problem, x0: np.ndarray, inlier: np.ndarray, o: BundleOptions, scale_px: float
                         ) -> tuple[np.ndarray, bool, str, int]:
    """Minimise the (Huber-weighted) squared residuals of the inlier observations; dense normal equations."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import splu

    fixed = np.zeros(len(x0), bool)
    fixed[6 * prob.root: 6 * prob.root + 6] = True
    if o.fix_extrinsics:
        fixed[: 6 * prob.nc] = True
    rowmask = np.repeat(inlier, 2)

    def weights(r: np.ndarray) -> np.ndarray:
        e = np.linalg.norm(r.reshape(-1, 2), axis=1)
        if o.loss == "linear":
            w = np.ones_like(e)
        else:
            w = np.where(e <= scale_px, 1.0, scale_px / np.maximum(e, 1e-12))
        return np.repeat(w, 2) * rowmask

    def cost(r: np.ndarray) -> float:
        e = np.linalg.norm(r.reshape(-1, 2), axis=1)[inlier]
        k = scale_px
        if o.loss == "linear":
            return float(np.sum(e ** 2))
        return float(np.sum(np.where(e <= k, e ** 2, 2 * k * e - k * k)))

    x = x0.copy()
    lam = 1e-3
    r, J = prob.jacobian(x)
    c = cost(r)
    nfev = 1
    for it in range(o.max_iterations):
        w = weights(r)
        Jw = J.multiply(w[:, None]).tocsr()
        free = np.nonzero(~fixed)[0]
        H = (J.T @ Jw).tocsr()[free][:, free].tocsc()  # sparse: frame blocks only couple to cameras
        g = (J.T @ (w * r))[free]
        diag = np.maximum(H.diagonal(), 1e-12)
        improved = False
        for _ in range(12):
            A = (H + diags(lam * diag)).tocsc()
            try:
                dx = np.zeros(len(x))
                dx[free] = -splu(A).solve(g)
            except RuntimeError:  # singular
                lam *= 10
                continue
            xn = x + dx
            rn = prob.residuals(xn)
            nfev += 1
            cn = cost(rn)
            if np.isfinite(cn) and cn < c:
                improved = True
                rel = (c - cn) / max(c, 1e-300)
                x, c = xn, cn
                lam = max(lam / 10, 1e-12)
                break
            lam *= 10
        if not improved:
            return x, True, f"converged: no further decrease after {it} iterations", nfev
        if rel < 1e-12 or np.max(np.abs(dx)) < 1e-12:
            return x, True, f"converged after {it + 1} iterations (relative decrease {rel:.1e})", nfev
        r, J = prob.jacobian(x)
    return x, False, f"maximum iterations ({o.max_iterations}) reached", nfev


def bundle_adjust(cameras: list[Camera], cam_from_rig: dict[str, Pose], rig_from_board: dict[int, Pose],
                  obs: Observations, board: Board, *, root: str, options: BundleOptions | None = None,
                  rig_name: str = "rig") -> BundleResult:
    """Refine a rig on board-corner observations (see the module docstring).

    Parameters
    ----------
    cameras : Cameras with initial intrinsics, in rig order (their poses are ignored)
    cam_from_rig : camera name -> initial (R, t); root maps to the identity and stays fixed
    rig_from_board : frame -> initial (R, t)
    obs : Observations; rows whose frame has no initial board pose are dropped

    Returns
    -------
    BundleResult (``success`` False with scipy's message when the solver fails)
    """
    o = options or BundleOptions()
    names = [c.name for c in cameras]
    frames = sorted(rig_from_board)
    keep = np.isin(obs.frame, frames) & np.array([names[i] in cam_from_rig for i in obs.cam], bool)
    obs = Observations(cam=obs.cam[keep], frame=obs.frame[keep], point=obs.point[keep], uv=obs.uv[keep])
    r = names.index(root)
    prob = _Problem(list(cameras), r, frames, obs, board, o)
    x0 = np.zeros(6 * (prob.nc + prob.nf) + prob.nc * prob.ni)
    for i, n in enumerate(names):
        R, t = cam_from_rig.get(n, (np.eye(3), np.zeros(3)))
        x0[6 * i: 6 * i + 6] = [*_rotvec(R), *t]
    for k, fnum in enumerate(frames):
        R, t = rig_from_board[fnum]
        x0[6 * (prob.nc + k): 6 * (prob.nc + k) + 6] = [*_rotvec(R), *t]
    if prob.ni:
        x0[6 * (prob.nc + prob.nf):] = prob.intr0[:, prob.free_intr].ravel()
    inlier = np.ones(len(obs.cam), bool)
    x, success, message, nfev = x0, False, "", 0
    scale = 1.0 if o.loss_scale_px is None else float(o.loss_scale_px)
    for rnd in range(4):
        x, success, message, n = _levenberg_marquardt(prob, x, inlier, o, scale)
        nfev += n
        r = prob.residuals(x).reshape(-1, 2)
        err = np.linalg.norm(r, axis=1)
        rms = float(np.sqrt(np.mean(err[inlier] ** 2)))
        new = err <= max(o.outlier_px, 4 * rms)
        new_scale = scale
        if o.loss_scale_px is None:
            new_scale = max(o.huber_sigmas * robust_sigma_px(r[new]), 1e-3)
        log.info("BA round %d: RMS %.4f px over %d observations, %d outliers, Huber at %.3f px; %s", rnd, rms,
                 int(inlier.sum()), int((~new).sum()), scale, message)
        if np.array_equal(new, inlier) and abs(new_scale - scale) <= 0.1 * scale:
            break
        inlier, scale = new, new_scale
    res = prob.residuals(x).reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum(res[inlier] ** 2, axis=1))))
    cam, fr, intr = prob.split(x)
    Rc = _rotvecs_to_matrices(cam[:, :3])
    Rf = _rotvecs_to_matrices(fr[:, :3])
    out_cams = []
    for i, c in enumerate(cameras):
        K = np.array([[intr[i, 0], 0, intr[i, 2]], [0, intr[i, 1], intr[i, 3]], [0, 0, 1.0]])
        out_cams.append(Camera(name=c.name, size_wh=c.size_wh, K=K, dist=intr[i, 4:9].copy(), R=Rc[i],
                               t=cam[i, 3:].copy(), serial=c.serial))
    rig = Rig(cameras=tuple(out_cams), name=rig_name)
    return BundleResult(rig=rig, rig_from_board={f: (Rf[k], fr[k, 3:].copy()) for k, f in enumerate(frames)},
                        observations=obs, residuals_px=res, inlier=inlier, rms_px=rms, success=success,
                        message=message, nfev=nfev,
                        metadata={"root": root, "n_observations": int(len(obs.cam)), "huber_px": scale,
                                  "n_outliers": int((~inlier).sum()),
                                  "solver": "Levenberg-Marquardt, grouped finite differences"})


def adjust_rig(cameras: list[Camera], cam_from_rig: dict[str, Pose], rig_from_board: dict[int, Pose],
               obs: Observations, board: Board, *, root: str, options: BundleOptions | None = None,
               rig_name: str = "rig") -> BundleResult:
    """The global rig bundle adjustment by ``options.backend`` (arguments and result of :func:`bundle_adjust`)."""
    o = options or BundleOptions()
    if BundleBackend(o.backend) is BundleBackend.PYCOLMAP:
        return bundle_adjust_colmap(cameras, cam_from_rig, rig_from_board, obs, board, root=root, options=o,
                                    rig_name=rig_name)
    return bundle_adjust(cameras, cam_from_rig, rig_from_board, obs, board, root=root, options=o, rig_name=rig_name)


@dataclass(kw_only=True)
class RigCalibration:
    """Everything :func:`calibrate_rig` found.

    Attributes
    ----------
    rig : Rig or None (None when it failed; ``reason`` says why)
    intrinsics : dict camera -> IntrinsicsResult
    extrinsics : ExtrinsicsResult
    bundle : BundleResult or None
    reason : str
    """

    rig: Rig | None
    intrinsics: dict
    extrinsics: object | None
    bundle: BundleResult | None
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.rig is not None and not self.reason


def observations_from_detections(detections, cameras: list[str]) -> Observations:
    """Flatten a SessionDetections' usable views into :class:`Observations` (``cameras`` order)."""
    rows_c, rows_f, rows_p, rows_uv = [], [], [], []
    for ci, cam in enumerate(cameras):
        for d in detections.usable(cam):
            rows_c.append(np.full(len(d.ids), ci))
            rows_f.append(np.full(len(d.ids), d.frame))
            rows_p.append(d.ids)
            rows_uv.append(d.corners)
    if not rows_c:
        return Observations(cam=np.zeros(0, np.int64), frame=np.zeros(0, np.int64), point=np.zeros(0, np.int64),
                            uv=np.zeros((0, 2)))
    return Observations(cam=np.concatenate(rows_c).astype(np.int64), frame=np.concatenate(rows_f).astype(np.int64),
                        point=np.concatenate(rows_p).astype(np.int64), uv=np.concatenate(rows_uv))


def view_angle_deg(board: Board, cam_from_board: Pose) -> float:
    """Angle between the board normal and the line of sight to the board centre, degrees (0: head-on)."""
    R, t = cam_from_board
    w, h = board.size_m
    c = R @ np.array([w / 2, h / 2, 0.0]) + t
    return float(np.degrees(np.arccos(np.clip(abs(R[:, 2] @ c) / np.linalg.norm(c), 0, 1))))


def calibrate_rig(detections, board: Board, *, intrinsics_options=None, bundle_options: BundleOptions | None = None,
                  initial: Rig | None = None, min_shared: int = 1, max_view_angle_deg: float = 60.0,
                  root: str | None = None, rig_name: str = "rig") -> RigCalibration:
    """Intrinsics per camera → extrinsics by chaining shared views → one global bundle adjustment.

    Parameters
    ----------
    detections : SessionDetections of a synchronised session
    initial : Rig, optional, intrinsics to start from (and keep, with ``refine_intrinsics=False``)
        instead of calibrating each camera alone
    min_shared : frames two cameras must share to be linked
    max_view_angle_deg : views seeing the board more obliquely than this are left out of extrinsics and
        bundle adjustment (grazing views give heavy-tailed, biased corners: on rendered ChArUco views the
        corner error RMS is 0.08 px below 50°, 0.13 px at 50–60°, 0.33 px at 60–70°, 0.56 px beyond)
    root : camera whose frame is the rig frame (default: the best-connected one)

    Returns
    -------
    RigCalibration; failed with a reason naming cameras when one has no intrinsics or is cut off
    """
    from calibration.extrinsics import board_in_rig, init_extrinsics
    from calibration.intrinsics import IntrinsicsOptions, IntrinsicsResult, board_pose_pnp, calibrate_intrinsics

    bo = bundle_options or BundleOptions()
    if intrinsics_options is None:  # COLMAP's OPENCV model has no k3: start from intrinsics without it
        intrinsics_options = IntrinsicsOptions(fix_k3=bo.fix_k3 or BundleBackend(bo.backend) is BundleBackend.PYCOLMAP)
    names = list(detections.cameras)
    intr: dict[str, IntrinsicsResult] = {}
    for n in names:
        if initial is not None and n in initial.names:
            cam = initial[n].with_pose(np.eye(3), np.zeros(3))
            poses = {d.frame: p for d in detections.usable(n) if (p := board_pose_pnp(cam, board, d)) is not None}
            intr[n] = IntrinsicsResult(camera=cam, frames=sorted(poses), board_poses=poses)
        else:
            views = [d for _, d in sorted(detections.views.get(n, {}).items())]
            intr[n] = calibrate_intrinsics(views, board, detections.size_wh.get(n, (1, 1)), name=n,
                                           options=intrinsics_options)
    bad = [n for n, r in intr.items() if not r.ok]
    if bad:
        good = [n for n in names if n not in bad]
        need = f", some shared with one of {', '.join(good)}" if good else ""
        return RigCalibration(rig=None, intrinsics=intr, extrinsics=None, bundle=None,
                              reason=f"cannot calibrate {', '.join(bad)}: " + "; ".join(intr[n].reason for n in bad)
                              + f". Each camera needs board views{need}")
    poses = {n: {k: p for k, p in intr[n].board_poses.items() if view_angle_deg(board, p) <= max_view_angle_deg}
             for n in names}
    ext = init_extrinsics(poses, names, min_shared=min_shared, root=root)
    if not ext.ok:
        return RigCalibration(rig=None, intrinsics=intr, extrinsics=ext, bundle=None, reason=ext.reason)
    rfb = board_in_rig(poses, ext.cam_from_rig)
    obs = observations_from_detections(detections, names)
    keep = np.array([int(f) in poses[names[c]] for c, f in zip(obs.cam, obs.frame, strict=True)], bool)
    obs = Observations(cam=obs.cam[keep], frame=obs.frame[keep], point=obs.point[keep], uv=obs.uv[keep])
    ba = adjust_rig([intr[n].camera for n in names], ext.cam_from_rig, rfb, obs, board, root=ext.root,
                    options=bo, rig_name=rig_name)
    reason = "" if ba.success else f"bundle adjustment did not converge: {ba.message}"
    return RigCalibration(rig=ba.rig if ba.success else None, intrinsics=intr, extrinsics=ext, bundle=ba,
                          reason=reason)
