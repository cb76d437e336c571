"""The world frame from a ground board (calibration.world, `hmdo calib charuco --world-frame`)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.boards import Board
from calibration.world import rig_in_world, world_from_ground_board
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.transforms import compose, invert, rotvec_to_matrix

BOARD = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)


def test_the_ground_board_is_centred_on_the_origin_face_up():
    R, t = world_from_ground_board(BOARD)
    w, h = BOARD.size_m
    centre = R @ np.array([w / 2, h / 2, 0.0]) + t
    assert np.allclose(centre, 0.0)
    assert np.allclose(R @ [1.0, 0, 0], [1, 0, 0])  # columns along world x
    assert np.allclose(R @ [0, 0, -1.0], [0, 0, 1])  # out of the print (board −z) is up
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_rig_in_world_undoes_any_gauge():
    true = make_rig(SynthRigOptions(n_cameras=4), seed=0)
    # the calibration's gauge: an arbitrary rig frame G = rig_from_world
    G = (rotvec_to_matrix(np.array([0.3, -1.2, 0.7])), np.array([0.4, -0.1, 1.5]))
    Gi = invert(*G)
    gauged = true.__class__(cameras=tuple(c.with_pose(*compose((c.R, c.t), Gi)) for c in true), name="x")
    world_from_board = world_from_ground_board(BOARD)
    rig_from_board = compose(G, world_from_board)
    back = rig_in_world(gauged, rig_from_board, world_from_board)
    for a, b in zip(back, true, strict=True):
        assert np.allclose(a.R, b.R, atol=1e-12) and np.allclose(a.t, b.t, atol=1e-12)
        assert np.array_equal(a.K, b.K)
    assert "ground board" in back.metadata["world"]
    with pytest.raises(ValueError, match="expected"):
        rig_in_world(gauged, (np.eye(3), np.zeros(2)), world_from_board)


def test_charuco_world_frame_puts_the_rig_in_the_table_frame(tmp_path, capsys):
    """Rendered board session whose frame 0 lies on the table → `calib charuco --world-frame 0` → the true
    rig in absolute terms (no gauge alignment), within what 3 cameras × 12 frames at 512×384 allow."""
    from hmdo_geom.cli import main
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.board import BoardSessionOptions, write_board_session

    root = tmp_path / "session"
    rig = make_rig(SynthRigOptions(n_cameras=3, elevation_range_deg=(40.0, 60.0)), seed=0)
    opts = BoardSessionOptions(n_frames=12, scale=0.25, max_tilt_deg=30, ground_frame=True)
    write_board_session(root, rig, BOARD, options=opts, seed=0)
    from calibration.boards import save_board

    save_board(tmp_path / "board.json", BOARD)
    out = tmp_path / "calib" / "rig.json"
    assert main(["calib", "charuco", str(root), "--board", str(tmp_path / "board.json"), "--out", str(out),
                 "--world-frame", "0"]) == 0
    est, true = load_rig(out), load_rig(root / "truth" / "rig.json")
    for a, b in zip(est, true, strict=True):
        dR = a.R @ b.R.T
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        centre = np.linalg.norm(-a.R.T @ a.t + b.R.T @ b.t)
        assert angle < 0.5 and centre < 3e-3, (a.name, angle, centre)
    # without the ground frame the world is a camera's frame: far from the table's
    out2 = tmp_path / "calib2" / "rig.json"
    assert main(["calib", "charuco", str(root), "--board", str(tmp_path / "board.json"), "--out", str(out2)]) == 0
    assert max(np.linalg.norm(a.t - b.t) for a, b in zip(load_rig(out2), true, strict=True)) > 0.1
    capsys.readouterr()
    assert main(["calib", "charuco", str(root), "--board", str(tmp_path / "board.json"), "--out", str(out2),
                 "--world-frame", "99"]) == 2
    assert "--world-frame 99" in capsys.readouterr().err
