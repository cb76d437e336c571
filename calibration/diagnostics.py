"""Calibration diagnostics: reprojection error per camera and frame, the co-visibility graph, board
coverage pictures, repeatability by resampling frames, a metric check against known board lengths,
and the comparison of an estimated rig with a true one (synthetic sessions)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from calibration.boards import Board
from hmdo_geom.rig import Rig

log = logging.getLogger(__name__)


def reprojection_report(bundle, cameras: list[str]) -> dict:
    """Per-camera and per-frame RMS reprojection error (pixels) of a BundleResult's inlier observations."""
    obs, res, inl = bundle.observations, bundle.residuals_px, bundle.inlier
    e2 = np.sum(res ** 2, axis=1)
    per_cam = {}
    for i, c in enumerate(cameras):
        m = (obs.cam == i) & inl
        per_cam[c] = {"rms_px": float(np.sqrt(e2[m].mean())) if m.any() else None, "n_observations": int(m.sum()),
                      "n_frames": int(len(np.unique(obs.frame[m]))), "n_outliers": int(((obs.cam == i) & ~inl).sum())}
    per_frame = {}
    for f in np.unique(obs.frame):
        m = (obs.frame == f) & inl
        per_frame[int(f)] = float(np.sqrt(e2[m].mean())) if m.any() else None
    return {"rms_px": float(bundle.rms_px), "per_camera": per_cam, "per_frame_rms_px": per_frame}


def covisibility_report(covis: np.ndarray, cameras: list[str], min_shared: int = 1) -> dict:
    """The co-visibility graph as a dict: shared-frame counts, components, and the cut-off cameras."""
    from calibration.extrinsics import connected_components, disconnection_message

    comps = connected_components(covis, min_shared)
    out = {"cameras": cameras, "shared_frames": covis.tolist(),
           "components": [[cameras[i] for i in c] for c in comps], "connected": len(comps) == 1}
    if len(comps) > 1:
        out["message"] = disconnection_message(cameras, comps, np.diag(covis))
    return out


def coverage_image(detections: list, size_wh: tuple[int, int], *, max_side: int = 640) -> np.ndarray:
    """(H, W, 3) uint8 picture of where board corners were seen in one camera: a dot per corner, coloured
    by view, on a grid whose cells turn green when covered; uncovered image regions stay dark."""
    import cv2

    w, h = size_wh
    s = min(1.0, max_side / max(w, h))
    W, H = max(1, int(round(w * s))), max(1, int(round(h * s)))
    img = np.full((H, W, 3), 30, np.uint8)
    gx, gy = 8, 6
    cover = np.zeros((gy, gx), np.int64)
    rng = np.random.default_rng(0)
    for d in detections:
        if not d.ok:
            continue
        uv = d.corners
        ix = np.clip((uv[:, 0] / w * gx).astype(int), 0, gx - 1)
        iy = np.clip((uv[:, 1] / h * gy).astype(int), 0, gy - 1)
        np.add.at(cover, (iy, ix), 1)
    for j in range(gy):
        for i in range(gx):
            if cover[j, i]:
                g = int(60 + 140 * min(1.0, cover[j, i] / 20))
                cv2.rectangle(img, (i * W // gx, j * H // gy), ((i + 1) * W // gx - 1, (j + 1) * H // gy - 1),
                              (20, g, 20), -1)
    for d in detections:
        if not d.ok:
            continue
        col = tuple(int(v) for v in rng.integers(120, 256, 3))
        for u, v in d.corners * s:
            cv2.circle(img, (int(round(u)), int(round(v))), 2, col, -1)
    frac = float((cover > 0).mean())
    cv2.putText(img, f"{len([d for d in detections if d.ok])} views, {100 * frac:.0f}% of cells covered",
                (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def board_lengths(rig: Rig, obs, board: Board, mask: np.ndarray | None = None) -> list[tuple[float, float]]:
    """(measured, true) metres for every known board length whose two corners were seen by ≥ 2 cameras
    in one frame; the corners are triangulated (DLT on undistorted normalised coordinates) with ``rig``."""
    m_all = np.ones(len(obs.cam), bool) if mask is None else mask
    out = []
    for f in np.unique(obs.frame):
        pts = {}
        m = (obs.frame == f) & m_all
        for pid in np.unique(obs.point[m]):
            mm = m & (obs.point == pid)
            if mm.sum() < 2:
                continue
            A = []
            for ci, uv in zip(obs.cam[mm], obs.uv[mm], strict=True):
                cam = rig[int(ci)]
                x, y = cam.undistort_pixels(uv[None])[0]
                P = np.hstack([cam.R, cam.t[:, None]])
                A += [x * P[2] - P[0], y * P[2] - P[1]]
            X = np.linalg.svd(np.asarray(A))[2][-1]
            pts[int(pid)] = X[:3] / X[3]
        for a, b, true in board.known_lengths():
            if a in pts and b in pts:
                out.append((float(np.linalg.norm(pts[a] - pts[b])), true))
    return out


def metric_check(bundle, board: Board) -> dict:
    """Board lengths measured by triangulating the refined board poses' corners in the rig frame, mm.

    The board is rigid in the adjustment, so its lengths are exact by construction there; instead each
    known length is measured from the corners *triangulated* from the cameras that saw them (DLT on
    undistorted rays), which tests the rig's metric scale independently of the board model.
    """
    errs = [1000 * (measured - true) for measured, true in board_lengths(bundle.rig, bundle.observations, board,
                                                                          bundle.inlier)]
    e = np.asarray(errs)
    if not len(e):
        return {"n_lengths": 0, "reason": "no known length had both ends seen by two cameras in one frame"}
    return {"n_lengths": int(len(e)), "mean_error_mm": float(e.mean()), "rms_error_mm": float(np.sqrt((e ** 2).mean())),
            "max_abs_error_mm": float(np.abs(e).max())}


@dataclass(frozen=True, kw_only=True)
class RigComparison:
    """Errors of an estimated rig against the true one after a rigid alignment (no scale).

    Attributes (per camera, rig order, and their maxima)
    ----------
    rotation_deg : (C,) float64, after the rigid alignment of centres and axes (below)
    rotation_gauge_free_deg : (C,) float64, after the rotation that best aligns the orientations alone
        (chordal mean of R_true_i^T R_est_i): the rig's world rotation is a free gauge, and fitting it to
        the centres lets their errors leak into every camera's rotation
    center_mm : (C,) float64; focal_pct : (C,) float64 (signed, fx and fy mean)
    principal_px : (C,) float64 |Δ(cx, cy)| in pixels
    """

    names: list[str]
    rotation_deg: np.ndarray
    center_mm: np.ndarray
    focal_pct: np.ndarray
    principal_px: np.ndarray
    rotation_gauge_free_deg: np.ndarray | None = None

    def summary(self) -> dict:
        g = self.rotation_gauge_free_deg
        return {"max_rotation_deg": float(self.rotation_deg.max()), "max_center_mm": float(self.center_mm.max()),
                "max_rotation_gauge_free_deg": float(g.max()) if g is not None else float("nan"),
                "max_abs_focal_pct": float(np.abs(self.focal_pct).max()),
                "max_principal_px": float(self.principal_px.max())}


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees (atan2 form: exact near 0, unlike arccos of the trace)."""
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(np.linalg.norm(v), 0.5 * (np.trace(R) - 1))))


def compare_rigs(est: Rig, true: Rig) -> RigComparison:
    """Align ``est`` to ``true`` (Kabsch on camera centres and points 0.1 m along each camera's x and z
    axes, so orientation counts) and report per-camera errors."""
    names = [c.name for c in true if c.name in est.names]
    if len(names) < 2:
        raise ValueError(f"compare_rigs: need 2 common cameras, got {names}")

    def anchors(rig):
        out = []
        for n in names:
            c = rig[n]
            out += [c.center, c.center + 0.1 * c.R[0], c.center + 0.1 * c.R[2]]
        return np.asarray(out)

    A, B = anchors(est), anchors(true)
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    Ra = Vt.T @ D @ U.T  # true_from_est
    rot, cen, foc, pp = [], [], [], []
    for n in names:
        e, t = est[n], true[n]
        R_al = e.R @ Ra.T
        c_al = Ra @ (e.center - ca) + cb
        rot.append(rotation_angle_deg(R_al @ t.R.T))
        cen.append(1000 * np.linalg.norm(c_al - t.center))
        foc.append(100 * ((e.K[0, 0] + e.K[1, 1]) / (t.K[0, 0] + t.K[1, 1]) - 1))
        pp.append(float(np.linalg.norm(e.K[:2, 2] - t.K[:2, 2])))
    from hmdo_geom.transforms import project_to_rotation

    G = project_to_rotation(np.sum([true[n].R.T @ est[n].R for n in names], axis=0))  # est_R ≈ true_R @ G
    gf = [rotation_angle_deg(est[n].R @ G.T @ true[n].R.T) for n in names]
    return RigComparison(names=names, rotation_deg=np.array(rot), center_mm=np.array(cen), focal_pct=np.array(foc),
                         principal_px=np.array(pp), rotation_gauge_free_deg=np.array(gf))


def repeatability(detections, board: Board, *, n_resamples: int = 5, fraction: float = 0.7, seed: int = 0,
                  **calib_kwargs) -> dict:
    """Recalibrate on random subsets of frames; the std of every camera's fx, fy, cx, cy and centre (mm,
    in the frame of one fixed root camera, whose own centre therefore has zero spread).

    Returns
    -------
    dict camera -> {"fx_std_px", "fy_std_px", "cx_std_px", "cy_std_px", "center_std_mm"} plus
    ``n_ok`` resamples that succeeded
    """
    from calibration.bundle import calibrate_rig
    from calibration.detect import SessionDetections

    rng = np.random.default_rng(seed)
    frames = sorted({f for c in detections.cameras for f in detections.views.get(c, {})})
    # one rig frame for every resample: the camera with the most usable views
    calib_kwargs.setdefault("root", max(detections.cameras, key=lambda c: len(detections.usable(c))))
    rigs = []
    for _ in range(n_resamples):
        keep = set(rng.choice(frames, size=max(3, int(round(fraction * len(frames)))), replace=False).tolist())
        sub = SessionDetections(cameras=list(detections.cameras), size_wh=dict(detections.size_wh),
                                views={c: {f: d for f, d in v.items() if f in keep}
                                       for c, v in detections.views.items()})
        cal = calibrate_rig(sub, board, **calib_kwargs)
        if cal.ok:
            rigs.append(cal.rig)
    out: dict = {"n_ok": len(rigs), "n_resamples": n_resamples}
    if len(rigs) < 2:
        return out
    for n in detections.cameras:
        K = np.stack([r[n].K for r in rigs])
        C = np.stack([r[n].center for r in rigs])
        out[n] = {"fx_std_px": float(K[:, 0, 0].std()), "fy_std_px": float(K[:, 1, 1].std()),
                  "cx_std_px": float(K[:, 0, 2].std()), "cy_std_px": float(K[:, 1, 2].std()),
                  "center_std_mm": float(1000 * np.sqrt(((C - C.mean(0)) ** 2).sum(1).mean()))}
    return out


def check_rig(rig: Rig, detections, board: Board, *, max_view_angle_deg: float = 60.0):
    """Hold a calibrated rig fixed and fit only a board pose per frame to new board views.

    Returns
    -------
    BundleResult (its residuals measure how well the rig explains the views) or None with no usable views
    """
    from calibration.bundle import (
        BundleOptions,
        Observations,
        bundle_adjust,
        observations_from_detections,
        view_angle_deg,
    )
    from calibration.extrinsics import board_in_rig
    from calibration.intrinsics import board_pose_pnp

    names = [n for n in detections.cameras if n in rig.names]
    missing = [n for n in detections.cameras if n not in rig.names]
    if missing:
        raise ValueError(f"session cameras {missing} are not in the rig (it has {rig.names})")
    for n in names:
        if tuple(detections.size_wh.get(n, rig[n].size_wh)) != tuple(rig[n].size_wh):
            raise ValueError(f"camera {n!r}: images are {detections.size_wh[n]}, the rig says {rig[n].size_wh}")
    poses = {}
    for n in names:
        cam0 = rig[n].with_pose(np.eye(3), np.zeros(3))
        poses[n] = {d.frame: p for d in detections.usable(n) if (p := board_pose_pnp(cam0, board, d)) is not None
                    and view_angle_deg(board, p) <= max_view_angle_deg}
    cam_from_rig = {n: (rig[n].R, rig[n].t) for n in names}
    rfb = board_in_rig(poses, cam_from_rig)
    if not rfb:
        return None
    obs = observations_from_detections(detections, names)
    keep = np.array([int(f) in poses[names[c]] for c, f in zip(obs.cam, obs.frame, strict=True)], bool)
    obs = Observations(cam=obs.cam[keep], frame=obs.frame[keep], point=obs.point[keep], uv=obs.uv[keep])
    return bundle_adjust([rig[n] for n in names], cam_from_rig, rfb, obs, board, root=names[0],
                         options=BundleOptions(refine_intrinsics=False, fix_extrinsics=True), rig_name=rig.name)
