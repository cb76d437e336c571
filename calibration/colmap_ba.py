"""The rig bundle adjustment of :mod:`calibration.bundle`, solved by pycolmap (Ceres).

The board is COLMAP's world: its corners are the 3D points, held constant (known geometry), and the
rig moves around it — one COLMAP frame per board pose, ``rig_from_world`` = rig_from_board. Every
camera is a sensor of one rig (``sensor_from_rig`` = cam_from_rig, refined by
``refine_sensor_from_rig``; the root camera is the reference sensor), and each image of a frame holds
that camera's detected corners as 2D points tracked to the corner's 3D point. Intrinsics are COLMAP's
``OPENCV`` model (fx, fy, cx, cy, k1, k2, p1, p2): it has no k3, which therefore stays 0 on this path.

Pixel origins are converted in one place (:mod:`hmdo_geom.conventions`: COLMAP's (0, 0) is the
top-left pixel's corner, OpenCV's its centre). The robust loss is Ceres' Huber on each corner's 2D
residual, with the same automatic threshold and outlier rounds as :func:`calibration.bundle.bundle_adjust`.
"""

from __future__ import annotations

import logging

import numpy as np

from calibration.boards import Board
from calibration.bundle_types import BundleOptions, BundleResult, Observations, Pose, robust_sigma_px
from hmdo_geom.camera import Camera
from hmdo_geom.conventions import colmap_from_opencv_pixels, colmap_K_from_opencv, opencv_K_from_colmap
from hmdo_geom.rig import Rig

log = logging.getLogger(__name__)

__all__ = ["build_reconstruction", "bundle_adjust_colmap", "colmap_opencv_params", "opencv_intrinsics_from_colmap"]


def _require_pycolmap():
    try:
        import pycolmap
    except ImportError as exc:  # pragma: no cover - pycolmap is a core dependency of the calib extra
        raise ImportError("the pycolmap bundle adjustment needs pycolmap (pip install 'hmdo-geom[calib]')") from exc
    return pycolmap


def _rigid(pycolmap, R: np.ndarray, t: np.ndarray):
    return pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(R, np.float64)), np.asarray(t, np.float64).reshape(3, 1))


def _pose(rigid) -> Pose:
    return np.asarray(rigid.rotation.matrix(), np.float64), np.asarray(rigid.translation, np.float64).reshape(3)


def colmap_opencv_params(camera: Camera) -> np.ndarray:
    """COLMAP ``OPENCV`` camera parameters of ``camera`` (its principal point moved to COLMAP's pixel origin).

    Returns
    -------
    (8,) float64: fx, fy, cx, cy (pixels, COLMAP origin), k1, k2, p1, p2 (k3 and higher terms are dropped)
    """
    K = colmap_K_from_opencv(camera.K)
    d = np.zeros(4)
    d[: min(4, camera.dist.size)] = camera.dist[:4]
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d], dtype=np.float64)


def opencv_intrinsics_from_colmap(params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`colmap_opencv_params`.

    Parameters
    ----------
    params : (8,) float64, COLMAP ``OPENCV`` parameters (fx, fy, cx, cy, k1, k2, p1, p2), COLMAP pixel origin

    Returns
    -------
    K : (3, 3) float64, OpenCV pixel origin
    dist : (5,) float64, OpenCV order (k1, k2, p1, p2, k3 = 0)
    """
    p = np.asarray(params, np.float64)
    if p.shape != (8,):
        raise ValueError(f"params: expected the 8 OPENCV parameters (fx, fy, cx, cy, k1, k2, p1, p2), got {p.shape}")
    K = opencv_K_from_colmap(np.array([[p[0], 0, p[2]], [0, p[1], p[3]], [0, 0, 1.0]]))
    return K, np.array([*p[4:8], 0.0])


def build_reconstruction(cameras: list[Camera], cam_from_rig: dict[str, Pose], rig_from_board: dict[int, Pose],
                         obs: Observations, board: Board, *, root: str, mask: np.ndarray | None = None):
    """A pycolmap Reconstruction of the board-calibration problem (see the module docstring).

    Returns
    -------
    (reconstruction, image_of) with ``image_of[(cam index, frame)]`` = COLMAP image id
    """
    pycolmap = _require_pycolmap()
    m = np.ones(len(obs.cam), bool) if mask is None else mask
    rec = pycolmap.Reconstruction()
    rig = pycolmap.Rig()
    rig.rig_id = 1
    names = [c.name for c in cameras]
    sensors = []
    for i, c in enumerate(cameras):
        cam = pycolmap.Camera(model="OPENCV", width=int(c.size_wh[0]), height=int(c.size_wh[1]),
                              params=colmap_opencv_params(c), camera_id=i + 1)
        rec.add_camera(cam)
        sensors.append(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, i + 1))
    r = names.index(root)
    rig.add_ref_sensor(sensors[r])
    for i, n in enumerate(names):
        if i != r and n in cam_from_rig:
            rig.add_sensor(sensors[i], _rigid(pycolmap, *cam_from_rig[n]))
    rec.add_rig(rig)
    P = board.corner_points()
    point_ids = {}
    for j in np.unique(obs.point[m]):
        point_ids[int(j)] = rec.add_point3D(P[int(j)], pycolmap.Track())
    image_of: dict[tuple[int, int], int] = {}
    order = np.lexsort((obs.cam, obs.frame))
    next_image = 1
    for fnum in sorted(rig_from_board):
        sel = order[(obs.frame[order] == fnum) & m[order]]
        if not len(sel):
            continue
        frame = pycolmap.Frame()
        frame.frame_id = int(fnum) + 1
        frame.rig_id = 1
        frame.rig_from_world = _rigid(pycolmap, *rig_from_board[fnum])
        images = []
        for ci in np.unique(obs.cam[sel]):
            rows = sel[obs.cam[sel] == ci]
            img = pycolmap.Image(name=f"{names[ci]}/{int(fnum):06d}", keypoints=colmap_from_opencv_pixels(obs.uv[rows]),
                                 camera_id=int(ci) + 1, image_id=next_image)
            img.frame_id = frame.frame_id
            frame.add_data_id(img.data_id)
            images.append((img, rows))
            image_of[(int(ci), int(fnum))] = next_image
            next_image += 1
        rec.add_frame(frame)
        for img, rows in images:
            rec.add_image(img)
            for k, row in enumerate(rows):
                rec.add_observation(point_ids[int(obs.point[row])], pycolmap.TrackElement(img.image_id, k))
        rec.register_frame(frame.frame_id)
    return rec, image_of


def _read_back(rec, cameras: list[Camera], frames: list[int], root: str, rig_name: str
               ) -> tuple[Rig, dict[int, Pose]]:
    pycolmap = _require_pycolmap()
    rig_c = rec.rig(1)
    out = []
    for i, c in enumerate(cameras):
        K, dist = opencv_intrinsics_from_colmap(rec.camera(i + 1).params)
        sid = pycolmap.sensor_t(pycolmap.SensorType.CAMERA, i + 1)
        R, t = (np.eye(3), np.zeros(3)) if c.name == root else _pose(rig_c.sensor_from_rig(sid))
        out.append(Camera(name=c.name, size_wh=c.size_wh, K=K, dist=dist, R=R, t=t,
                          serial=c.serial))
    rfb = {f: _pose(rec.frame(f + 1).rig_from_world) for f in frames if rec.exists_frame(f + 1)}
    return Rig(cameras=tuple(out), name=rig_name), rfb


def _residuals(rig: Rig, rfb: dict[int, Pose], obs: Observations, board: Board) -> np.ndarray:
    """(M, 2) detected minus projected, pixels (NaN for observations whose frame has no pose)."""
    P = board.corner_points()
    res = np.full((len(obs.cam), 2), np.nan)
    for f, (R, t) in rfb.items():
        mf = obs.frame == f
        for ci in np.unique(obs.cam[mf]):
            rows = np.nonzero(mf & (obs.cam == ci))[0]
            uv, _ = rig[int(ci)].project(P[obs.point[rows]] @ R.T + t)
            res[rows] = obs.uv[rows] - uv
    return res


def bundle_adjust_colmap(cameras: list[Camera], cam_from_rig: dict[str, Pose], rig_from_board: dict[int, Pose],
                         obs: Observations, board: Board, *, root: str, options: BundleOptions | None = None,
                         rig_name: str = "rig") -> BundleResult:
    """:func:`calibration.bundle.bundle_adjust` with pycolmap's bundle adjuster (same arguments and result).

    Intrinsics are refined (focal lengths, principal points and OPENCV distortion) unless
    ``options.refine_intrinsics`` is False; ``fix_extrinsics`` holds every sensor_from_rig constant.
    """
    pycolmap = _require_pycolmap()
    o = options or BundleOptions()
    names = [c.name for c in cameras]
    frames = sorted(rig_from_board)
    keep = np.isin(obs.frame, frames) & np.array([names[i] in cam_from_rig for i in obs.cam], bool)
    obs = Observations(cam=obs.cam[keep], frame=obs.frame[keep], point=obs.point[keep], uv=obs.uv[keep])
    cams = [c.with_pose(np.eye(3), np.zeros(3)) for c in cameras]
    k3 = [c.name for c in cams if c.dist.size > 4 and np.any(c.dist[4:] != 0)]
    if k3:
        log.warning("pycolmap BA: OPENCV cameras have no k3 (or higher terms): dropped for %s", ", ".join(k3))
    cfr, rfb = dict(cam_from_rig), dict(rig_from_board)
    inlier = np.ones(len(obs.cam), bool)
    scale = 1.0 if o.loss_scale_px is None else float(o.loss_scale_px)
    message, iterations, success = "", 0, False
    for rnd in range(4):
        rec, _ = build_reconstruction(cams, cfr, rfb, obs, board, root=root, mask=inlier)
        config = pycolmap.BundleAdjustmentConfig()
        for image_id in rec.reg_image_ids():
            config.add_image(image_id)
        for pid in rec.point3D_ids():
            config.add_constant_point(pid)
        if o.fix_extrinsics:
            for i in range(len(cams)):
                if names[i] != root:
                    config.set_constant_sensor_from_rig_pose(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, i + 1))
        ba = pycolmap.BundleAdjustmentOptions()
        ba.refine_focal_length = ba.refine_principal_point = ba.refine_extra_params = o.refine_intrinsics
        ba.refine_sensor_from_rig = not o.fix_extrinsics
        ba.refine_rig_from_world = True
        ba.refine_points3D = False
        ba.print_summary = False
        ba.ceres.loss_function_type = (pycolmap.LossFunctionType.TRIVIAL if o.loss == "linear"
                                       else pycolmap.LossFunctionType.HUBER)
        ba.ceres.loss_function_scale = scale
        ba.ceres.solver_options.max_num_iterations = o.max_iterations
        ba.ceres.solver_options.function_tolerance = 1e-12
        ba.ceres.solver_options.gradient_tolerance = 1e-12
        ba.ceres.solver_options.parameter_tolerance = 1e-12
        summary = pycolmap.create_default_bundle_adjuster(ba, config, rec).solve()
        iterations += 1
        success = bool(summary.is_solution_usable())
        message = str(summary.brief_report()).strip()
        rig, rfb_new = _read_back(rec, cams, frames, root, rig_name)
        cfr = {c.name: (c.R, c.t) for c in rig}
        rfb.update(rfb_new)
        r = _residuals(rig, rfb, obs, board)
        err = np.linalg.norm(r, axis=1)
        rms = float(np.sqrt(np.nanmean(err[inlier] ** 2)))
        new = np.isfinite(err) & (err <= max(o.outlier_px, 4 * rms))
        new_scale = scale if o.loss_scale_px is not None else max(o.huber_sigmas * robust_sigma_px(r[new]), 1e-3)
        log.info("pycolmap BA round %d: RMS %.4f px over %d observations, %d outliers, Huber at %.3f px; %s", rnd,
                 rms, int(inlier.sum()), int((~new).sum()), scale, message)
        if np.array_equal(new, inlier) and abs(new_scale - scale) <= 0.1 * scale:
            break
        inlier, scale = new, new_scale
    res = _residuals(rig, rfb, obs, board)
    rms = float(np.sqrt(np.nanmean(np.sum(res[inlier] ** 2, axis=1))))
    return BundleResult(rig=rig, rig_from_board={f: rfb[f] for f in frames}, observations=obs, residuals_px=res,
                        inlier=inlier, rms_px=rms, success=success, message=message, nfev=iterations,
                        metadata={"root": root, "n_observations": int(len(obs.cam)), "huber_px": scale,
                                  "n_outliers": int((~inlier).sum()),
                                  "solver": "pycolmap bundle adjustment (Ceres), OPENCV cameras, constant board "
                                            "points, refine_sensor_from_rig"})
