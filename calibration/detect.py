"""Board detection in images and over a whole capture session (all cameras × frames, in a thread pool).

Every image gets a :class:`ImageDetection` record — found corners with sub-pixel positions (OpenCV
pixel origin: (0, 0) is the centre of the top-left pixel), or the reason nothing usable was found.

A two-sided board (:mod:`hmdo_geom.board`) is looked for twice: in the image (its front face) and in the
image mirrored left–right (its back face, whose print a camera behind the board sees mirrored; OpenCV's
ArUco decoder reads no mirrored marker). Corners found in the mirror image ``m`` are mapped back to the
image by ``u = width − 1 − u_m`` (pixel centres), and get the back face's ids ``n_corners + k``. A view
in which both faces are found (only possible at grazing angles, or with a misdetection) keeps the face
with more corners. Measured with OpenCV 5.1 on DICT_4X4_50: a mirrored print decodes a couple of markers as
other ids (8 and 9 on a 7×5 board) but yields no ChArUco corner from them, so a view's wrong face comes
out empty; only an image holding both prints can repeat an id, and CharucoDetector then gives nothing.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from calibration.boards import Board, BoardFace, BoardType

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class DetectOptions:
    """Attributes
    ----------
    min_corners : int, fewest corners for a usable view (ChArUco; a chessboard needs all)
    subpix_window : int, half-size of cv2.cornerSubPix's search window, pixels
    workers : int, threads (OpenCV releases the GIL while detecting)
    """

    min_corners: int = 6
    subpix_window: int = 5
    workers: int = 2


@dataclass(frozen=True, kw_only=True)
class ImageDetection:
    """What was found in one image.

    Attributes
    ----------
    camera : str
    frame : int
    ids : (N,) int64 corner ids (:meth:`Board.corner_points` rows)
    corners : (N, 2) float64 pixels, OpenCV origin
    image_size_wh : (width, height)
    reason : str, empty when usable, else why the view is not used
    path : str, the image file (or "")
    face : BoardFace, the board face whose corners these are (ids ≥ ``n_corners`` on the back)
    """

    camera: str
    frame: int
    ids: np.ndarray
    corners: np.ndarray
    image_size_wh: tuple[int, int]
    reason: str = ""
    path: str = ""
    face: BoardFace = BoardFace.FRONT

    @property
    def ok(self) -> bool:
        return not self.reason

    def record(self) -> dict:
        return {"camera": self.camera, "frame": self.frame, "path": self.path, "n_corners": int(len(self.ids)),
                "face": str(self.face), "ok": self.ok, "reason": self.reason}


def _gray(image: np.ndarray, board: Board) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        raise ValueError(f"image: expected uint8, got {img.dtype}")
    return 255 - img if board.inverted else img


def detect_board(image: np.ndarray, board: Board, *, options: DetectOptions | None = None, camera: str = "",
                 frame: int = 0, path: str = "") -> ImageDetection:
    """Find the board's corners in one RGB or grey uint8 image (both faces of a two-sided board).

    Returns
    -------
    ImageDetection; ``reason`` says why nothing usable was found (never raises for a missed board)
    """
    o = options or DetectOptions()
    gray = _gray(image, board)
    found = [_detect_face(gray, board, o, face) for face in board.faces]
    best = max(range(len(found)), key=lambda i: len(found[i][0]))  # the front wins a tie
    ids, corners, n_markers = found[best]
    face = board.faces[best]
    common = dict(camera=camera, frame=frame, image_size_wh=(gray.shape[1], gray.shape[0]), path=path, face=face)
    if board.type is BoardType.CHESSBOARD:
        return ImageDetection(**common, ids=ids, corners=corners, reason="" if len(ids) else "chessboard not found")
    if len(ids) < o.min_corners:
        return ImageDetection(**common, ids=np.zeros(0, np.int64), corners=np.zeros((0, 2)),
                              reason=f"{len(ids)} ChArUco corners from {n_markers} markers (need {o.min_corners})"
                              + (" on either face" if board.two_sided else ""))
    return ImageDetection(**common, ids=ids, corners=corners)


def _detect_face(gray: np.ndarray, board: Board, o: DetectOptions, face: BoardFace
                 ) -> tuple[np.ndarray, np.ndarray, int]:
    """(ids (N,) int64 sorted, corners (N, 2) float64 pixels, markers found) of one face in a grey image
    (N may be 0).

    The back face is detected in the image mirrored left–right and its corners mapped back.
    """
    back = face is BoardFace.BACK
    img = np.ascontiguousarray(gray[:, ::-1]) if back else gray
    ids, uv, n_markers = (_detect_chessboard if board.type is BoardType.CHESSBOARD else _detect_charuco)(img, board, o)
    if back:
        uv = np.column_stack([gray.shape[1] - 1 - uv[:, 0], uv[:, 1]])
        ids = board.face_ids(ids, BoardFace.BACK)
    return ids, uv, n_markers


def _detect_chessboard(gray: np.ndarray, board: Board, o: DetectOptions) -> tuple[np.ndarray, np.ndarray, int]:
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, pts = cv2.findChessboardCorners(gray, board.inner_xy, flags=flags)
    if not found:
        return np.zeros(0, np.int64), np.zeros((0, 2)), 0
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    pts = cv2.cornerSubPix(gray, pts, (o.subpix_window, o.subpix_window), (-1, -1), crit)
    return np.arange(board.n_corners, dtype=np.int64), pts.reshape(-1, 2).astype(np.float64), 0


def _detect_charuco(gray: np.ndarray, board: Board, o: DetectOptions) -> tuple[np.ndarray, np.ndarray, int]:
    import cv2

    det = cv2.aruco.CharucoDetector(board.cv_board())
    ch_corners, ch_ids, marker_corners, _ = det.detectBoard(gray)
    n_markers = 0 if marker_corners is None else len(marker_corners)
    if ch_ids is None or not len(ch_ids):
        return np.zeros(0, np.int64), np.zeros((0, 2)), n_markers
    ids = ch_ids.reshape(-1).astype(np.int64)  # CharucoDetector refines each corner in its marker gaps
    order = np.argsort(ids)
    return ids[order], ch_corners.reshape(-1, 2).astype(np.float64)[order], n_markers


@dataclass(kw_only=True)
class SessionDetections:
    """Detections of a session: ``views[camera][frame]`` and the image sizes per camera.

    Attributes
    ----------
    cameras : list of str, session order
    views : dict camera -> dict frame -> ImageDetection (every image tried, usable or not)
    size_wh : dict camera -> (width, height)
    """

    cameras: list[str]
    views: dict[str, dict[int, ImageDetection]] = field(default_factory=dict)
    size_wh: dict[str, tuple[int, int]] = field(default_factory=dict)

    def usable(self, camera: str) -> list[ImageDetection]:
        return [d for _, d in sorted(self.views.get(camera, {}).items()) if d.ok]

    def records(self) -> list[dict]:
        return [d.record() for c in self.cameras for _, d in sorted(self.views.get(c, {}).items())]

    def to_npz_dict(self) -> dict:
        """Flat arrays for ``np.savez``: cam index, frame, corner id, u, v per observation."""
        rows = [(ci, d.frame, i, u, v) for ci, c in enumerate(self.cameras) for d in self.usable(c)
                for i, (u, v) in zip(d.ids, d.corners, strict=True)]
        a = np.array(rows, dtype=np.float64).reshape(-1, 5)
        return {"camera": a[:, 0].astype(np.int64), "frame": a[:, 1].astype(np.int64),
                "corner_id": a[:, 2].astype(np.int64), "uv": a[:, 3:5], "camera_names": np.array(self.cameras)}


def detect_session(session, board: Board, *, options: DetectOptions | None = None,
                   frames: list[int] | None = None, cameras: list[str] | None = None,
                   progress: Callable[[int, int], None] | None = None) -> SessionDetections:
    """Detect the board in every (camera, frame) image of a session, in ``options.workers`` threads.

    Parameters
    ----------
    session : hmdo_geom.dataset.Session
    frames : frame indices to use (default all); for an unsynchronised session each camera's own images
    progress : callable(done, total), optional

    Raises
    ------
    ValueError : an image cannot be read (naming the file), or the session holds no images
    """
    o = options or DetectOptions()
    cams = list(cameras or session.camera_names)
    jobs = []
    for cam in cams:
        n = session.n_frames_of(cam) if session.manifest is None else session.n_frames
        gaps = set(session.missing.get(cam, ()))  # frames the camera lacks (an imported recording's drops)
        for k in (frames if frames is not None else range(n)):
            if k < n and k not in gaps:
                jobs.append((cam, k))
    if not jobs:
        raise ValueError(f"{session.root}: empty session: no images to detect a board in")

    def run(job: tuple[str, int]) -> ImageDetection:
        cam, k = job
        path = session.frames[cam][k] if session.frames.get(cam) else Path(str(session.videos.get(cam, "")))
        img = session.image(cam, k)
        return detect_board(img, board, options=o, camera=cam, frame=k, path=str(path))

    out = SessionDetections(cameras=cams)
    with ThreadPoolExecutor(max_workers=max(1, o.workers)) as pool:
        for i, det in enumerate(pool.map(run, jobs)):
            out.views.setdefault(det.camera, {})[det.frame] = det
            out.size_wh.setdefault(det.camera, det.image_size_wh)
            if det.image_size_wh != out.size_wh[det.camera]:
                raise ValueError(f"{det.path}: image size {det.image_size_wh} differs from camera {det.camera!r}'s "
                                 f"other images {out.size_wh[det.camera]}")
            if progress is not None:
                progress(i + 1, len(jobs))
    n_ok = sum(len(out.usable(c)) for c in cams)
    log.info("board found in %d of %d images", n_ok, len(jobs))
    return out


def merge_detections(*sessions: SessionDetections) -> SessionDetections:
    """The detections of several sessions of one rig as one, frames renumbered one after another.

    The cameras must not have moved between the sessions (the rig bundle adjustment holds every
    cam_from_rig fixed across frames); the board may differ in pose only (one board definition). Use:
    a ring session that sees a two-sided board held upright, plus a short session in which the board
    is turned to face each camera in turn, tilted (docs/calibration.md, "two-sided boards") — the upright
    views alone leave the principal points weakly determined, and the camera rotations follow them.

    Parameters
    ----------
    *sessions : SessionDetections, the same cameras (and image sizes) in each

    Returns
    -------
    SessionDetections with session k's frame f numbered ``f + sum of the earlier sessions' frame spans``

    Raises
    ------
    ValueError : no sessions, or the sessions' cameras or image sizes differ
    """
    if not sessions:
        raise ValueError("merge_detections: expected at least one SessionDetections")
    first = sessions[0]
    out = SessionDetections(cameras=list(first.cameras), size_wh=dict(first.size_wh))
    offset = 0
    for k, s in enumerate(sessions):
        if sorted(s.cameras) != sorted(first.cameras):
            raise ValueError(f"merge_detections: session {k} has cameras {sorted(s.cameras)}, expected "
                             f"{sorted(first.cameras)} (one rig)")
        for c, wh in s.size_wh.items():
            if tuple(out.size_wh.setdefault(c, wh)) != tuple(wh):
                raise ValueError(f"merge_detections: session {k}: camera {c!r} images are {tuple(wh)}, expected "
                                 f"{tuple(out.size_wh[c])}")
        span = 0
        for c, views in s.views.items():
            for f, d in views.items():
                out.views.setdefault(c, {})[f + offset] = replace(d, frame=d.frame + offset)
                span = max(span, f + 1)
        offset += span
    return out
