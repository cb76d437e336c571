"""Boards, detection and intrinsics: analytic board geometry, detection on rendered boards against
their true projections, and the real OpenCV stereo chessboard set against its published numbers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.boards import Board, board_from_dict, load_board, printable_board, save_board
from calibration.detect import SessionDetections, detect_board
from calibration.intrinsics import calibrate_intrinsics
from hmdo_geom.camera import Camera
from hmdo_geom.fileio import read_image
from hmdo_geom.transforms import look_at


def test_corner_points_match_opencv_charuco():
    for sq in ((7, 5), (6, 6)):
        b = Board(squares_xy=sq, square_size=0.03, marker_size=0.022, legacy_pattern=sq[1] % 2 == 0)
        assert np.allclose(b.cv_board().getChessboardCorners(), b.corner_points(), atol=1e-7)
    b = Board(type="chessboard", squares_xy=(10, 7), square_size=0.025)
    assert b.inner_xy == (9, 6) and b.n_corners == 54
    row, col, diag = b.known_lengths()
    assert row[2] == pytest.approx(8 * 0.025) and col[2] == pytest.approx(5 * 0.025)
    assert diag[2] == pytest.approx(np.hypot(8, 5) * 0.025)


def test_board_json_roundtrip_and_errors(tmp_path):
    b = Board(squares_xy=(9, 7), square_size=0.03, marker_size=0.022, dictionary="DICT_5X5_100")
    save_board(tmp_path / "board.json", b)
    assert load_board(tmp_path / "board.json") == b
    with pytest.raises(ValueError, match="marker_size"):
        board_from_dict({"type": "charuco", "squares_xy": [5, 5], "square_size": 0.02, "marker_size": 0.03,
                         "dictionary": "DICT_4X4_50"})
    with pytest.raises(ValueError, match="type"):
        board_from_dict({"type": "circles", "squares_xy": [5, 5], "square_size": 0.02})
    with pytest.raises(ValueError, match="dictionary"):  # 20×20 squares need 200 markers
        board_from_dict({"type": "charuco", "squares_xy": [20, 20], "square_size": 0.02, "marker_size": 0.015,
                         "dictionary": "DICT_4X4_50"})
    (tmp_path / "bad.json").write_text(json.dumps({"type": "chessboard", "squares_xy": [5, 5]}))
    with pytest.raises(ValueError, match="bad.json: square_size: missing"):
        load_board(tmp_path / "bad.json")


def test_printable_board_size_at_dpi():
    b = Board(squares_xy=(5, 4), square_size=0.0254, marker_size=0.018, legacy_pattern=True)
    img = printable_board(b, dpi=100)
    # 100 px per square; half a square of margin each side; a caption below
    assert img.shape[1] == 600 and img.shape[0] > 500 and img.dtype == np.uint8


def _render_planar(board: Board, cam: Camera, world_from_board) -> np.ndarray:
    """Ray-cast the board texture through a camera, 4 × 4 supersampled (a small independent renderer)."""
    import cv2

    tex, mpx = board.texture(px_per_square=60)
    m = 0.5 * 60
    R, t = world_from_board
    big = cam.scaled(4)
    o, d = big.pixel_rays(normalize=False)
    n = R[:, 2]
    s = ((t - o[0]) @ n) / (d @ n)
    p = (o[0] + s[:, None] * d - t) @ R
    w, h = big.size_wh
    col = (p[:, 0] / mpx + m - 0.5).astype(np.float32).reshape(h, w)
    row = (p[:, 1] / mpx + m - 0.5).astype(np.float32).reshape(h, w)
    img = cv2.remap(tex.astype(np.float32), col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=128)
    return np.round(cv2.resize(img, cam.size_wh, interpolation=cv2.INTER_AREA)).astype(np.uint8)


def test_charuco_detection_subpixel_against_truth():
    b = Board(squares_xy=(7, 5), square_size=0.04, marker_size=0.028)
    R, t = look_at(np.array([0.05, -0.1, -0.6]), np.array([0.14, 0.1, 0.0]), up=np.array([0.0, -1.0, 0.0]))
    cam = Camera(name="c", size_wh=(640, 480), K=[[600, 0, 319.5], [0, 600, 239.5], [0, 0, 1]], R=R, t=t)
    img = _render_planar(b, cam, (np.eye(3), np.zeros(3)))
    det = detect_board(img, b)
    assert det.ok and len(det.ids) == b.n_corners
    uv, _ = cam.project(b.corner_points()[det.ids])
    err = np.linalg.norm(det.corners - uv, axis=1)
    assert np.median(err) < 0.1 and err.max() < 0.35  # pixel-centre origin, no 0.5 px bias
    miss = detect_board(np.full((480, 640), 128, np.uint8), b)
    assert not miss.ok and "ChArUco corners" in miss.reason


@pytest.fixture(scope="module")
def stereo(shared_data):
    root = shared_data / "calib" / "opencv_stereo"
    board = Board(type="chessboard", squares_xy=(10, 7), square_size=1.0)  # square units, like the reference
    dets = SessionDetections(cameras=["left", "right"])
    for side in dets.cameras:
        for p in sorted(root.glob(f"{side}*.jpg")):
            d = detect_board(read_image(p), board, camera=side, frame=int(p.stem[-2:]), path=str(p))
            dets.views.setdefault(side, {})[d.frame] = d
            dets.size_wh[side] = d.image_size_wh
    return root, board, dets


def test_real_stereo_intrinsics(stereo):
    _, board, dets = stereo
    assert all(len(dets.usable(s)) == 13 for s in dets.cameras)
    res = calibrate_intrinsics(dets.usable("left"), board, (640, 480), name="left")
    assert res.ok
    assert res.camera.K[0, 0] == pytest.approx(536.07, rel=0.01)
    assert res.camera.K[0, 2] == pytest.approx(342.37, abs=3.0)
    assert res.rms_px <= 0.45


def test_real_stereo_rig_baseline(stereo):
    import cv2

    from calibration.bundle import calibrate_rig

    root, board, dets = stereo
    cal = calibrate_rig(dets, board)
    assert cal.ok, cal.reason
    assert cal.bundle.rms_px <= 0.45
    right = cal.rig["right"]
    fs = cv2.FileStorage(str(root / "reference_extrinsic.yml"), cv2.FILE_STORAGE_READ)
    T_ref = fs.getNode("T").mat().reshape(3)
    R_ref = fs.getNode("R").mat()
    fs.release()
    assert np.linalg.norm(right.t) == pytest.approx(3.344, rel=0.01)
    assert np.linalg.norm(right.t) == pytest.approx(np.linalg.norm(T_ref), rel=0.01)
    ang = np.degrees(np.arccos(np.clip((np.trace(right.R @ R_ref.T) - 1) / 2, -1, 1)))
    # the reference run fixed a rational model with cx 328.8 (ours and the independent run: 342.4), which
    # turns the pair by ~1°: agree to 2°
    assert ang < 2.0
    assert cal.rig["left"].K[0, 0] == pytest.approx(536.07, rel=0.01)


def test_cli_board(tmp_path):
    from hmdo_geom.cli import main

    assert main(["calib", "board", "--squares", "5", "4", "--square-m", "0.0254", "--marker-m", "0.018", "--legacy",
                 "--dpi", "100", "--out", str(tmp_path / "b.png"), "--board-json", str(tmp_path / "b.json")]) == 0
    assert read_image(tmp_path / "b.png").shape[1] == 600
    assert load_board(tmp_path / "b.json").legacy_pattern


def test_board_session_parallel_identical_and_above_table(tmp_path):
    """Rendering in 2 processes gives the same images as in one; every board pose stays above the table."""
    from hmdo_geom.synth.board import BoardSessionOptions, read_board_truth, write_board_session
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    board = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)
    rig = make_rig(SynthRigOptions(n_cameras=2), seed=0)
    opts = BoardSessionOptions(n_frames=3, scale=0.125, face_cameras=True, center_spread=0.3, max_tilt_deg=40)
    for name, workers in (("a", 1), ("b", 2)):
        res = write_board_session(tmp_path / name, rig, board, options=opts, seed=3, workers=workers)
        assert res["n_rendered"] == 6
    for cam in rig.names:
        for k in range(3):
            a, b = (read_image(tmp_path / n / "cams" / cam / f"{k:06d}.png") for n in "ab")
            assert np.array_equal(a, b)
    m = 0.5 * board.square_size
    w, h = board.size_m
    outline = np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]])
    assert all((outline @ R.T + t)[:, 2].min() >= 0 for R, t in read_board_truth(tmp_path / "a"))
