"""The feature-based path on a synthetic textured panel moving in front of the rig (no board)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.diagnostics import compare_rigs
from calibration.sfm import SfmOptions, calibrate_sfm
from hmdo_geom.dataset import read_session
from hmdo_geom.rig import load_rig
from hmdo_geom.synth.board import BoardSessionOptions, write_texture_session
from hmdo_geom.synth.rig import SynthRigOptions, make_rig


def test_sfm_recovers_rig_with_known_intrinsics_and_distance(tmp_path):
    pytest.importorskip("pycolmap")
    rig = make_rig(SynthRigOptions(n_cameras=3), seed=0)
    write_texture_session(tmp_path / "s", rig, seed=0,
                          options=BoardSessionOptions(n_frames=4, scale=0.25, max_tilt_deg=35, center_spread=0.10))
    true = load_rig(tmp_path / "s" / "truth" / "rig.json")
    d = float(np.linalg.norm(true["cam_00"].center - true["cam_02"].center))
    res = calibrate_sfm(read_session(tmp_path / "s"), tmp_path / "work",
                        options=SfmOptions(intrinsics=true, known_distance=("cam_00", "cam_02", d)))
    assert res.ok, res.reason
    assert res.scale_source == "known_distance" and res.rig.names == true.names
    s = compare_rigs(res.rig, true).summary()
    # 4 frames of a textured panel at 512×384; SIFT keypoints ~0.3 px: poses to ~0.1°, centres to ~mm
    assert s["max_rotation_deg"] < 0.3 and s["max_center_mm"] < 5.0
    assert res.rms_px < 1.0
    c = res.rig
    assert np.linalg.norm(c["cam_00"].center - c["cam_02"].center) == pytest.approx(d, rel=1e-9)
