import numpy as np
import pytest

from hmdo_geom.dataset import SessionLayout, read_session
from hmdo_geom.fileio import read_image, read_json
from hmdo_geom.mesh.primitives import box
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.synth.render import RenderOptions
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.synth.session import DEPTH_SCALE, SynthSessionOptions, object_trajectory, write_synth_session


def _box() -> TriMesh:
    return box((0.10, 0.08, 0.12), center=(0.0, 0.0, 0.06))  # base on the table, top at 0.12 m


OPTS = SynthSessionOptions(n_frames=3, fps=60.0, render=RenderOptions(scale=0.0625))


def test_session_layout_truth_and_resume(tmp_path):
    rig = make_rig(SynthRigOptions(n_cameras=3), seed=2)
    out = tmp_path / "session"
    res = write_synth_session(out, rig, _box(), options=OPTS, seed=5)
    assert res.rendered == [0, 1, 2] and res.skipped == []
    session = read_session(out)
    assert session.camera_names == ["cam_00", "cam_01", "cam_02"]
    assert session.n_frames == 3 and session.manifest.synthetic
    assert session.image("cam_01", 2).shape == (96, 128, 3)
    ts = session.timestamps()
    assert len(ts) == 9 and abs(ts[(2, "cam_00")] - 2 / 60) < 1e-3
    layout = SessionLayout(out)
    poses = read_json(layout.truth / "object_poses.json")["frames"]
    assert len(poses) == 3
    # the truth depth map matches the camera-frame z of the posed box's top centre
    R, t = np.array(poses[1]["R"]), np.array(poses[1]["t"])
    top = R @ np.array([0.0, 0.0, 0.12]) + t
    cam = make_rig(SynthRigOptions(n_cameras=3), seed=2)[0].scaled(0.0625)
    uv, z = cam.project(top[None])
    depth = read_image(layout.truth_image("depth", "cam_00", 1), unchanged=True) / DEPTH_SCALE
    u, v = np.round(uv[0]).astype(int)
    assert abs(depth[v, u] - z[0]) < 5e-3
    mask = read_image(layout.truth_image("masks", "cam_00", 1), unchanged=True)
    assert mask[v, u] == 255
    # resume: remove one file of frame 1; only frame 1 is rendered again, byte-identical
    target = layout.image("cam_02", 1)
    before = target.read_bytes()
    target.unlink()
    res2 = write_synth_session(out, rig, _box(), options=OPTS, seed=5)
    assert res2.rendered == [1] and res2.skipped == [0, 2]
    assert target.read_bytes() == before
    assert not list(out.rglob(".*.png"))  # no temporary files left behind


def test_trajectory_is_smooth_and_on_the_table():
    poses = object_trajectory(60, fps=30.0, seed=1)
    t = np.array([p[1] for p in poses])
    assert np.allclose(t[:, 2], 0) and np.allclose(t[0], 0)
    assert np.abs(np.diff(t, axis=0)).max() < 0.01  # < 1 cm per frame at 30 fps
    for R, _ in poses:
        np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-12)  # stays upright


def test_bad_sessions(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_session(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no manifest.json and no camera folders"):
        read_session(tmp_path / "empty")
    rig = make_rig(SynthRigOptions(n_cameras=2), seed=0)
    out = tmp_path / "s"
    write_synth_session(out, rig, _box(), options=SynthSessionOptions(n_frames=2, render=RenderOptions(scale=0.05)))
    SessionLayout(out).image("cam_01", 1).unlink()
    with pytest.raises(ValueError, match=r"cam_01: expected 2 frames \(manifest n_frames\), found 1"):
        read_session(out)
