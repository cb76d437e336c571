"""``hmdo object pose`` on a tiny synthetic session: outputs, resume, and one-line errors (exit 2)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from hmdo_geom.cli import main
from hmdo_geom.fileio import read_json, write_png
from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.rig import load_rig, save_rig
from hmdo_geom.synth.dolls import make_doll
from hmdo_geom.synth.render import RenderOptions
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.synth.session import SynthSessionOptions, write_synth_session

FAST = ["--population", "100", "--generations", "6", "--tracking-population", "60", "--overlays", "1"]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("objpose_cli") / "session"
    rig = make_rig(SynthRigOptions(n_cameras=4, distortion=False), seed=0)
    write_synth_session(root, rig, make_doll("rabbit", seed=0),
                        options=SynthSessionOptions(n_frames=2, render=RenderOptions(scale=1 / 8)), seed=0)
    return root


def _args(session, out, *extra, masks=None, rig=None, template=None):
    t = session / "truth"
    return ["object", "pose", str(session), "--rig", str(rig or t / "rig.json"), "--template",
            str(template or t / "object.ply"), "--masks", str(masks or t / "masks"), "--out", str(out), *FAST, *extra]


def test_pose_command_writes_poses_report_overlays_and_resumes(session, tmp_path, capsys):
    out = tmp_path / "seq"
    assert main(_args(session, out)) == 0
    poses = read_json(out / "poses.json")
    assert poses["frame_of"] == "world_from_object" and poses["units"] == "metres"
    assert [f["frame"] for f in poses["frames"]] == [0, 1]
    truth = read_json(session / "truth" / "object_poses.json")["frames"]
    v = load_mesh(session / "truth" / "object.ply").vertices
    c = 0.5 * (v.min(0) + v.max(0))
    for f, g in zip(poses["frames"], truth, strict=True):
        assert f["ok"] and np.asarray(f["R"]).shape == (3, 3) and len(f["rotvec"]) == 3
        assert f["miou"] > 0.5, f["miou"]  # accuracy is tested in test_search; here 16×12-pixel coarse levels
        centre, true_centre = np.asarray(f["R"]) @ c + f["t"], np.asarray(g["R"]) @ c + g["t"]
        assert np.linalg.norm(centre - true_centre) < 0.02  # the object's centre, whatever the rotation
    report = read_json(out / "reports" / "object_pose.json")
    assert report["n_ok"] == 2 and report["provenance"]["tool"] == "hmdo object pose"
    assert len(list((out / "overlays" / "pose").glob("*/*.png"))) == 4  # one frame, four cameras
    assert main(_args(session, out)) == 0  # resume: nothing recomputed
    again = read_json(out / "poses.json")
    assert [f["seconds"] for f in again["frames"]] == [f["seconds"] for f in poses["frames"]]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hmdo: error:"), err
    return err[0]


def test_empty_masks_exit_2_with_one_line(session, tmp_path, capsys):
    masks = tmp_path / "empty"
    for cam in load_rig(session / "truth" / "rig.json"):
        for k in range(2):
            write_png(masks / cam.name / f"{k:06d}.png", np.zeros(cam.size_wh[::-1], np.uint8))
    assert main(_args(session, tmp_path / "seq", masks=masks)) == 2
    assert "no frame gave a pose" in _one_error_line(capsys)


def test_template_that_does_not_load_exits_2(session, tmp_path, capsys):
    bad = tmp_path / "bad.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    assert main(_args(session, tmp_path / "seq", template=bad)) == 2
    assert "bad.ply" in _one_error_line(capsys)
    assert main(_args(session, tmp_path / "seq", template=tmp_path / "missing.ply")) == 2
    assert "missing.ply" in _one_error_line(capsys)


def test_rig_mask_camera_mismatch_exits_2(session, tmp_path, capsys):
    rig = load_rig(session / "truth" / "rig.json")
    renamed = tmp_path / "rig.json"
    from dataclasses import replace

    save_rig(renamed, replace(rig, cameras=(replace(rig.cameras[0], name="cam_99"), *rig.cameras[1:])))
    assert main(_args(session, tmp_path / "seq", rig=renamed)) == 2
    assert "camera mismatch" in _one_error_line(capsys)
    small = tmp_path / "small.json"
    save_rig(small, rig.scaled(0.5))
    assert main(_args(session, tmp_path / "seq2", rig=small)) == 2
    assert "camera mismatch" in _one_error_line(capsys)
    shutil.rmtree(tmp_path / "seq2", ignore_errors=True)
