"""Temporal smoothing and mask-folder checks of the sequence driver."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.fileio import write_png
from hmdo_geom.objpose.estimate import Pose
from hmdo_geom.objpose.track import mask_frames, smooth_pose
from hmdo_geom.transforms import rotvec_to_matrix


def _pose(yaw: float, x: float) -> Pose:
    return Pose(R=rotvec_to_matrix(np.array([0.0, 0.0, yaw])), t=np.array([x, 0.0, 0.0]))


def test_smoothing_keeps_a_constant_velocity_motion_and_damps_a_jump():
    hist = [_pose(0.0, 0.0), _pose(0.1, 0.01)]
    on_track = smooth_pose(_pose(0.2, 0.02), hist, 0.5)
    np.testing.assert_allclose(on_track.R, _pose(0.2, 0.02).R, atol=1e-12)
    np.testing.assert_allclose(on_track.t, [0.02, 0, 0], atol=1e-12)
    jump = smooth_pose(_pose(0.4, 0.06), hist, 0.5)  # prediction is (0.2, 0.02): halfway
    yaw = np.arctan2(jump.R[1, 0], jump.R[0, 0])
    assert np.isclose(yaw, 0.3) and np.isclose(jump.t[0], 0.04)
    raw = _pose(0.4, 0.06)
    assert smooth_pose(raw, hist, 0.0) is raw and smooth_pose(raw, hist[:1], 0.5) is raw


def test_mask_frames_needs_every_rig_camera(tmp_path):
    for cam in ("cam_00", "cam_01"):
        for k in (0, 1, 2):
            if cam == "cam_01" and k == 2:
                continue
            write_png(tmp_path / cam / f"{k:06d}.png", np.zeros((4, 4), np.uint8))
    assert mask_frames(tmp_path, ["cam_00", "cam_01"]) == [0, 1]
    with pytest.raises(ValueError, match="camera mismatch.*cam_02"):
        mask_frames(tmp_path, ["cam_00", "cam_02"])
    with pytest.raises(FileNotFoundError):
        mask_frames(tmp_path / "nope", ["cam_00"])
