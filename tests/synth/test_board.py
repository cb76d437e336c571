"""Synthetic board sessions: layout, truth, and rendered corners where the true rig projects them."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.boards import Board, load_board
from calibration.detect import detect_session
from hmdo_geom.dataset import read_session
from hmdo_geom.rig import load_rig
from hmdo_geom.synth.board import BoardSessionOptions, board_trajectory, read_board_truth, write_board_session
from hmdo_geom.synth.rig import SynthRigOptions, make_rig

BOARD = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)


def test_trajectory_faces_up_within_tilt():
    poses = board_trajectory(BOARD, 50, center=(0, 0, 0.15), spread=0.1, max_tilt_deg=30, seed=1)
    for R, t in poses:
        front = -R[:, 2]  # the print faces −z_board
        assert np.degrees(np.arccos(front @ [0, 0, 1])) <= 30 + 1e-9
        c = R @ [BOARD.size_m[0] / 2, BOARD.size_m[1] / 2, 0] + t
        assert np.linalg.norm(c - [0, 0, 0.15]) <= 0.1 + 1e-9
    again = board_trajectory(BOARD, 50, center=(0, 0, 0.15), spread=0.1, max_tilt_deg=30, seed=1)
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(poses, again, strict=True))
    cam = np.array([[0.6, 0.0, 0.5]])
    for R, t in board_trajectory(BOARD, 20, center=(0, 0, 0.15), spread=0.1, max_tilt_deg=20, seed=2,
                                 face_towards=cam):
        c = R @ [BOARD.size_m[0] / 2, BOARD.size_m[1] / 2, 0] + t
        v = (cam[0] - c) / np.linalg.norm(cam[0] - c)
        assert np.degrees(np.arccos(np.clip(-R[:, 2] @ v, -1, 1))) <= 20 + 1e-6


def test_board_session_renders_true_corners(tmp_path):
    rig = make_rig(SynthRigOptions(n_cameras=2), seed=0)
    opts = BoardSessionOptions(n_frames=4, scale=0.25, max_tilt_deg=25)
    res = write_board_session(tmp_path / "s", rig, BOARD, options=opts, seed=2)
    assert res["n_rendered"] == 8
    again = write_board_session(tmp_path / "s", rig, BOARD, options=opts, seed=2)
    assert again["n_rendered"] == 0 and again["n_skipped"] == 8  # resume keeps complete images
    session = read_session(tmp_path / "s")
    assert session.manifest.synthetic and session.n_frames == 4 and session.camera_names == rig.names
    assert load_board(tmp_path / "s" / "board.json") == BOARD
    true = load_rig(tmp_path / "s" / "truth" / "rig.json")
    assert true[0].size_wh == (512, 384)
    poses = read_board_truth(tmp_path / "s")
    dets = detect_session(session, BOARD)
    errs = []
    for cam in true:
        for d in dets.usable(cam.name):
            R, t = poses[d.frame]
            uv, _ = cam.project(BOARD.corner_points()[d.ids] @ R.T + t)
            errs.append(np.linalg.norm(d.corners - uv, axis=1))
    e = np.concatenate(errs)
    assert len(e) >= 4 * BOARD.n_corners
    # blur, noise, uneven light and 2×2 supersampling: corners land within a few hundredths of a pixel
    # typically; grazing views are worse, so the median and the 95th percentile are checked
    assert np.median(e) < 0.1 and np.percentile(e, 95) < 0.5


def test_blind_camera_never_shows_the_board(tmp_path):
    rig = make_rig(SynthRigOptions(n_cameras=2), seed=0)
    res = write_board_session(tmp_path / "s", rig, BOARD, seed=0,
                              options=BoardSessionOptions(n_frames=2, scale=0.15, blind_cameras=("cam_01",)))
    assert "cam_01" not in res["visible"]
    dets = detect_session(read_session(tmp_path / "s"), BOARD)
    assert not dets.usable("cam_01")


def test_bad_options():
    with pytest.raises(ValueError, match="scale"):
        BoardSessionOptions(scale=0)


def test_cli_synth_board(tmp_path):
    from hmdo_geom.cli import main
    from hmdo_geom.rig import save_rig

    save_rig(tmp_path / "rig.json", make_rig(SynthRigOptions(n_cameras=2), seed=0))
    assert main(["synth", "board", "--rig", str(tmp_path / "rig.json"), "--out", str(tmp_path / "s"),
                 "--n-frames", "1", "--scale", "0.1", "--supersample", "1"]) == 0
    assert read_session(tmp_path / "s").n_frames == 1 and (tmp_path / "s" / "truth" / "board_poses.json").is_file()
    assert main(["synth", "board", "--rig", str(tmp_path / "rig.json"), "--out", str(tmp_path / "s2"),
                 "--blind", "cam_09"]) == 2


def test_upright_trajectory_turns_about_the_vertical():
    from hmdo_geom.synth.board import upright_pose

    R0 = upright_pose(0.0)
    assert np.allclose(R0[:, 1], [0, 0, -1]) and np.allclose(-R0[:, 2], [0, -1, 0])  # rows down, front to −y
    assert np.allclose(R0 @ R0.T, np.eye(3)) and np.linalg.det(R0) == pytest.approx(1.0)
    poses = board_trajectory(BOARD, 60, center=(0, 0, 0.3), spread=0.1, max_tilt_deg=20, seed=3, upright=True,
                             max_yaw_deg=45)
    for R, _ in poses:
        front = -R[:, 2]
        assert np.degrees(np.arcsin(abs(front[2]))) <= 20 + 1e-9  # the normal within the tilt of horizontal
        yaw = np.degrees(np.arctan2(front[0], -front[1]))  # 0: facing −y
        assert abs(yaw) <= 45 + 20 + 1e-6
    with pytest.raises(ValueError, match="upright, face_cameras"):
        BoardSessionOptions(upright=True, face_cameras=True)


def test_cli_synth_two_sided_upright(tmp_path):
    from hmdo_geom.cli import main
    from hmdo_geom.rig import save_rig

    save_rig(tmp_path / "rig.json", make_rig(SynthRigOptions(n_cameras=2), seed=0))
    args = ["synth", "board", "--rig", str(tmp_path / "rig.json"), "--n-frames", "1", "--scale", "0.1",
            "--supersample", "1"]
    assert main(args + ["--out", str(tmp_path / "s"), "--two-sided", "--thickness-m", "0.005", "--upright",
                        "--max-yaw-deg", "30"]) == 0
    b = load_board(tmp_path / "s" / "board.json")
    assert b.two_sided and b.thickness == 0.005
    assert main(args + ["--out", str(tmp_path / "s2"), "--thickness-m", "0.005"]) == 2
    assert main(args + ["--out", str(tmp_path / "s3"), "--upright", "--face-cameras"]) == 2
