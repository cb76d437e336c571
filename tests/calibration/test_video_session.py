"""Intrinsics from a session given as one video per camera (CONVENTIONS.md): frames are read one by one."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from calibration.boards import Board
from hmdo_geom.cli import main
from hmdo_geom.dataset import read_session
from hmdo_geom.rig import load_rig
from hmdo_geom.synth.board import BoardSessionOptions, write_board_session
from hmdo_geom.synth.rig import SynthRigOptions, make_rig

BOARD = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)


@pytest.fixture(scope="module")
def video_session(tmp_path_factory):
    """Board frames rendered for two cameras, each camera's frames then written as one lossless video."""
    root = tmp_path_factory.mktemp("video")
    rig = make_rig(SynthRigOptions(n_cameras=2, elevation_range_deg=(40.0, 60.0)), seed=1)
    write_board_session(root / "frames", rig, BOARD, options=BoardSessionOptions(n_frames=10, scale=0.25,
                                                                               max_tilt_deg=30), seed=1)
    frames = read_session(root / "frames")
    out = root / "videos" / "cams"
    out.mkdir(parents=True)
    for cam in frames.camera_names:
        first = frames.image(cam, 0)
        h, w = first.shape[:2]
        writer = cv2.VideoWriter(str(out / f"{cam}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (w, h))
        assert writer.isOpened()
        for k in range(frames.n_frames):
            writer.write(np.ascontiguousarray(frames.image(cam, k)[:, :, ::-1]))
        writer.release()
    board_path = root / "board.json"
    board_path.write_text(json.dumps({"type": "charuco", "squares_xy": [7, 5], "square_size": 0.05,
                                      "marker_size": 0.035, "dictionary": "DICT_4X4_50", "legacy_pattern": False}))
    return root, load_rig(root / "frames" / "truth" / "rig.json"), board_path


def test_video_session_is_read_frame_by_frame(video_session):
    root, _, _ = video_session
    s = read_session(root / "videos")
    assert s.manifest is None and sorted(s.videos) == s.camera_names
    assert s.n_frames == 10 and s.n_frames_of(s.camera_names[0]) == 10
    img = s.image(s.camera_names[0], 9)
    assert img.ndim == 3 and img.dtype == np.uint8


def test_intrinsics_from_videos(video_session, tmp_path):
    root, true, board = video_session
    out = tmp_path / "rig.json"
    assert main(["-q", "calib", "intrinsics", str(root / "videos"), "--board", str(board), "--out", str(out)]) == 0
    rig = load_rig(out)
    assert rig.metadata.get("extrinsics") == "unknown"
    for cam in rig.cameras:
        t = next(c for c in true.cameras if c.name == cam.name)
        # 10 views at 512×384 through MJPG compression: focal length within 2 %
        assert abs(cam.K[0, 0] / t.K[0, 0] - 1) < 0.02
