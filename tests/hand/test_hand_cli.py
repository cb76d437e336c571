"""``hmdo synth hand`` and the argument checks of ``hmdo synth sequence``."""

import numpy as np

from hmdo_geom.cli import main
from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.mesh.topology import topology_report


def test_synth_hand_writes_closed_left_hand(tmp_path):
    out = tmp_path / "hand.ply"
    assert main(["synth", "hand", "--out", str(out), "--side", "left"]) == 0
    mesh = load_mesh(out)
    rep = topology_report(mesh)
    assert rep.is_watertight and rep.genus == 0 and rep.n_components == 1
    assert 6000 < rep.n_vertices < 7600
    # the left hand's thumb points to -y (the right hand's to +y): most thumb-side mass is at y < 0
    assert np.mean(mesh.vertices[:, 1]) < 0.0


def test_synth_sequence_bad_input(tmp_path, capsys):
    assert main(["synth", "sequence", "--doll", "unicorn", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "unicorn" in err and err.count("\n") == 1
    assert main(["synth", "sequence", "--doll", "tiger", "--n-frames", "0", "--out", str(tmp_path / "s")]) == 2


# --------------------------------------------------------------------------- hmdo hand track / personalise
def _tiny_session(tmp_path, model, n=3):
    """A session folder holding only kp2d.json (no images, no manifest), its rig, the true poses and the model."""
    from hmdo_geom.hand.kp2d import Keypoints2D, write_kp2d
    from hmdo_geom.rig import save_rig
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    rig = make_rig(SynthRigOptions(n_cameras=4), seed=0).scaled(0.125)
    rng = np.random.default_rng(0)
    th = model.sample_pose(rng, spread=0.5)
    th[3:6] = np.array([0.0, 0.0, 0.12]) - model.joints[0]
    thetas = np.stack([th + np.r_[np.zeros(3), 0.002 * k, 0.0, 0.0, np.zeros(22)] for k in range(n)])
    pts = np.zeros((n, len(rig), 1, 21, 2))
    for f in range(n):
        X = model.keypoints(thetas[f])
        for v, cam in enumerate(rig):
            pts[f, v, 0] = cam.project(X)[0] + rng.normal(0, 0.3, (21, 2))
    kp = Keypoints2D(frames=np.arange(n), cameras=tuple(rig.names), hands=("right",), points=pts,
                     confidence=np.full(pts.shape[:-1], 0.9), backend="test")
    session = tmp_path / "session"
    session.mkdir()
    write_kp2d(session / "kp2d.json", kp)
    save_rig(tmp_path / "rig.json", rig)
    model_path = tmp_path / "hand_model.npz"
    model.save(model_path)
    return session, rig, thetas, model_path


def test_hand_track_and_personalise_cli(tmp_path, right_hand):
    from hmdo_geom.hand.track import read_track

    session, rig, thetas, model_path = _tiny_session(tmp_path, right_hand)
    common = [str(session), "--rig", str(tmp_path / "rig.json"), "--hand-model", str(model_path)]
    assert main(["hand", "personalise", *common, "--frames", "0:3", "--out", str(tmp_path / "subject.json")]) == 0
    assert main(["hand", "track", *common, "--out", str(tmp_path / "seq"), "--shape", str(tmp_path / "subject.json"),
                 "--frames", "1:3", "--side", "right"]) == 0
    tr = read_track(tmp_path / "seq")["right"]
    assert tr["frames"].tolist() == [1, 2] and tr["status"] == ["tracked", "tracked"]
    assert tr["shape"] is not None and len(tr["shape"]) == 16
    truth = np.stack([right_hand.keypoints(t) for t in thetas[1:]])
    # the shape was fitted to these detections: the tracked hand stays within a few millimetres
    assert np.max(np.linalg.norm(tr["keypoints"] - truth, axis=2)) < 6e-3
    assert (tmp_path / "seq" / "hand" / "000002.ply").is_file()


def test_hand_track_cli_bad_input(tmp_path, capsys, right_hand):
    from hmdo_geom.fileio import write_json
    from hmdo_geom.rig import load_rig, rig_to_dict

    session, rig, _, model_path = _tiny_session(tmp_path, right_hand, n=1)
    d = rig_to_dict(load_rig(tmp_path / "rig.json"))
    d["cameras"][1]["name"] = "cam_99"
    write_json(tmp_path / "other_rig.json", d)
    capsys.readouterr()
    args = ["hand", "track", str(session), "--hand-model", str(model_path), "--out", str(tmp_path / "seq")]
    assert main([*args, "--rig", str(tmp_path / "other_rig.json")]) == 2
    err = capsys.readouterr().err
    assert "camera mismatch" in err and "cam_99" in err and err.count("\n") == 1
    assert not (tmp_path / "seq").exists()
    assert main([*args, "--rig", str(tmp_path / "rig.json"), "--keypoints", str(tmp_path / "nope.json")]) == 2
    assert "nope.json" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{not json")
    assert main([*args, "--rig", str(tmp_path / "rig.json"), "--keypoints", str(tmp_path / "bad.json")]) == 2
    assert "bad.json" in capsys.readouterr().err
    assert main([*args, "--rig", str(tmp_path / "rig.json"), "--frames", "7:9"]) == 2
    assert "--frames" in capsys.readouterr().err
    # a rig at another scale than the session's images (full-size rig, images at 1/8)
    from hmdo_geom.fileio import write_png
    from hmdo_geom.rig import save_rig

    cam = rig.cameras[0]
    write_png(session / "cams" / cam.name / "000000.png", np.zeros((cam.size_wh[1], cam.size_wh[0], 3), np.uint8))
    save_rig(tmp_path / "full_rig.json", rig.scaled(8.0))
    assert main([*args, "--rig", str(tmp_path / "full_rig.json")]) == 2
    err = capsys.readouterr().err
    assert "size_wh" in err and err.count("\n") == 1
