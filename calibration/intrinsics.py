"""Per-camera intrinsics from board views (OpenCV pinhole + distortion; fisheye optional).

OpenCV's planar calibration wants each view's object points on z = 0; a two-sided board's back corners
lie on z = thickness (:mod:`hmdo_geom.board`), so every view is solved in its face's plane and the pose is
moved back to the board frame (:func:`face_plane_points`, :func:`board_from_face_plane_pose`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from calibration.boards import Board
from calibration.detect import ImageDetection
from hmdo_geom.camera import Camera

log = logging.getLogger(__name__)


class LensModel(StrEnum):
    PINHOLE = "pinhole"   # OpenCV k1 k2 p1 p2 k3
    FISHEYE = "fisheye"   # OpenCV fisheye (Kannala–Brandt k1..k4); reported, not storable in rig.json


@dataclass(frozen=True, kw_only=True)
class IntrinsicsOptions:
    """Attributes
    ----------
    model : LensModel
    fix_k3 : bool, keep k3 = 0 (advisable with few or central views)
    zero_tangential : bool, keep p1 = p2 = 0
    min_views : int, fewest usable views per camera
    min_corners_per_view : int (ChArUco views with fewer corners are skipped: PnP needs ≥ 6 non-collinear)
    """

    model: LensModel = LensModel.PINHOLE
    fix_k3: bool = False
    zero_tangential: bool = False
    min_views: int = 3
    min_corners_per_view: int = 6


@dataclass(kw_only=True)
class IntrinsicsResult:
    """One camera's intrinsics, or why there are none.

    Attributes
    ----------
    camera : Camera or None (pose = identity: extrinsics unknown)
    rms_px : float, OpenCV's RMS reprojection error
    frames : list of int, the views used
    board_poses : dict frame -> (R (3, 3), t (3,)) cam_from_board, metres
    per_view_rms_px : dict frame -> float
    reason : str, empty on success
    fisheye_D : (4,) float64, fisheye coefficients when model is FISHEYE
    """

    camera: Camera | None
    rms_px: float = float("nan")
    frames: list[int] = field(default_factory=list)
    board_poses: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    per_view_rms_px: dict[int, float] = field(default_factory=dict)
    reason: str = ""
    fisheye_D: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.camera is not None and not self.reason


def _usable(dets: list[ImageDetection], o: IntrinsicsOptions) -> list[ImageDetection]:
    return [d for d in dets if d.ok and len(d.ids) >= o.min_corners_per_view]


def _non_planar_ok(board: Board, d: ImageDetection) -> bool:
    """A view whose corners all lie on one board row or column gives a degenerate homography."""
    nx = board.inner_xy[0]
    k = board.front_ids(d.ids)
    return len(np.unique(k % nx)) > 1 and len(np.unique(k // nx)) > 1


def face_plane_points(board: Board, ids: np.ndarray) -> tuple[np.ndarray, float]:
    """Object points of one view in its face's plane, and that plane's z in the board frame.

    Parameters
    ----------
    ids : (N,) int64 corner ids of one face

    Returns
    -------
    points : (N, 3) float64, metres, z = 0 (the board frame shifted along z by ``plane_z``)
    plane_z : float, metres (0 for the front, ``thickness`` for the back of a two-sided board)
    """
    P = board.corner_points()[np.asarray(ids, np.int64)]
    z = float(P[0, 2]) if len(P) else 0.0
    if len(P) and np.ptp(P[:, 2]) > 0:
        raise ValueError(f"ids: expected the corners of one board face, got {int(board.face_of(ids).sum())} back "
                         f"and {int((~board.face_of(ids)).sum())} front corners")
    return P - np.array([0.0, 0.0, z]), z


def board_from_face_plane_pose(R: np.ndarray, t: np.ndarray, plane_z: float) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_board from cam_from_plane, the plane being the board frame shifted by ``plane_z`` along z.

    ``x_plane = x_board − (0, 0, plane_z)``, so ``t_board = t − R (0, 0, plane_z)``; metres.
    """
    return R, np.asarray(t, np.float64).reshape(3) - plane_z * np.asarray(R)[:, 2]


def calibrate_intrinsics(detections: list[ImageDetection], board: Board, size_wh: tuple[int, int], *,
                         name: str, options: IntrinsicsOptions | None = None) -> IntrinsicsResult:
    """Calibrate one camera from its board views.

    Parameters
    ----------
    detections : that camera's ImageDetections (unusable ones are skipped)
    size_wh : (width, height) pixels
    name : camera name

    Returns
    -------
    IntrinsicsResult (``reason`` set, camera None, when there are too few views or OpenCV fails)
    """
    import cv2

    o = options or IntrinsicsOptions()
    views = [d for d in _usable(detections, o) if _non_planar_ok(board, d)]
    if len(views) < o.min_views:
        return IntrinsicsResult(camera=None, reason=f"camera {name!r}: {len(views)} usable board views, "
                                f"need {o.min_views} (of {len(detections)} images)")
    planes = [face_plane_points(board, d.ids) for d in views]
    obj = [p.astype(np.float32).reshape(-1, 1, 3) for p, _ in planes]
    img = [d.corners.astype(np.float32).reshape(-1, 1, 2) for d in views]
    w, h = size_wh
    f0 = 0.8 * max(w, h)
    K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1.0]])
    try:
        if o.model is LensModel.FISHEYE:
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            rms, K, D, rvecs, tvecs = cv2.fisheye.calibrate(obj, img, (w, h), K0.copy(), np.zeros(4), flags=flags)
            dist, fisheye_D = np.zeros(5), np.asarray(D, np.float64).reshape(-1)
        else:
            flags = cv2.CALIB_USE_INTRINSIC_GUESS
            if o.fix_k3:
                flags |= cv2.CALIB_FIX_K3
            if o.zero_tangential:
                flags |= cv2.CALIB_ZERO_TANGENT_DIST
            rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), K0.copy(), np.zeros(5), flags=flags)
            fisheye_D = None
    except cv2.error as exc:
        return IntrinsicsResult(camera=None, reason=f"camera {name!r}: OpenCV calibration failed: "
                                f"{str(exc).strip().splitlines()[-1]}")
    K = np.asarray(K, np.float64)
    K[0, 1] = 0.0
    cam = Camera(name=name, size_wh=(w, h), K=K, dist=np.asarray(dist, np.float64).reshape(-1)[:5])
    poses, per_view = {}, {}
    for d, rv, tv, op, ip, (_, z) in zip(views, rvecs, tvecs, obj, img, planes, strict=True):
        poses[d.frame] = board_from_face_plane_pose(cv2.Rodrigues(rv)[0], tv, z)
        if fisheye_D is None:
            proj, _ = cv2.projectPoints(op, rv, tv, K, dist)
            per_view[d.frame] = float(np.sqrt(np.mean(np.sum((proj - ip).reshape(-1, 2) ** 2, axis=1))))
    log.info("%s: fx=%.2f fy=%.2f cx=%.2f cy=%.2f RMS %.3f px from %d views", name, K[0, 0], K[1, 1], K[0, 2],
             K[1, 2], rms, len(views))
    return IntrinsicsResult(camera=cam, rms_px=float(rms), frames=[d.frame for d in views], board_poses=poses,
                            per_view_rms_px=per_view, fisheye_D=fisheye_D)


def board_pose_pnp(camera: Camera, board: Board, det: ImageDetection) -> tuple[np.ndarray, np.ndarray] | None:
    """cam_from_board (R, t) of one view by PnP with known intrinsics, or None when it fails."""
    import cv2

    if len(det.ids) < 4:
        return None
    obj, z = face_plane_points(board, det.ids)
    ok, rv, tv = cv2.solvePnP(obj, det.corners, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rv, tv = cv2.solvePnPRefineLM(obj, det.corners, camera.K, camera.dist, rv, tv)
    return board_from_face_plane_pose(cv2.Rodrigues(rv)[0], tv, z)
