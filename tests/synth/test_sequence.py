"""Synthetic hand–doll sequences: session layout, ground truth, contact solve, determinism, simulated detector."""

import json

import numpy as np
import pytest

from hmdo_geom.dataset import read_session
from hmdo_geom.hand.model import HandModel
from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.synth.dolls import make_doll
from hmdo_geom.synth.keypoints import SimulatedDetectorOptions, detect
from hmdo_geom.synth.render import RenderOptions
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.synth.sequence import (
    InteractionForm,
    SequenceOptions,
    plan_motion,
    write_interaction_sequence,
)


@pytest.fixture(scope="module")
def hand() -> HandModel:
    return HandModel.build("right")


@pytest.fixture(scope="module")
def tiger() -> TriMesh:
    return make_doll("tiger", seed=0, target_vertices=6300)


def test_rotate_motion_carries_hand_with_doll(hand, tiger):
    # 8 frames: the fewest with two hold frames (s = 4/7, 5/7) between which the doll turns (by 14°); the planner
    # solves the 4 pressed frames (30 frames solved 16 for the same checks)
    n = 8
    mo = plan_motion(hand, tiger, "rotate", n_frames=n, seed=2)
    yaw = [np.arctan2(R[1, 0], R[0, 0]) for R in mo.object_R]
    turn = np.rad2deg(np.angle(np.exp(1j * (yaw[-1] - yaw[0]))))
    assert turn == pytest.approx(35.0, abs=0.5)
    assert mo.object_t[-1, 2] == pytest.approx(0.03, abs=1e-6)
    # during the hold the contact tips stay put in the doll frame while the doll turns
    hold = [k for k in range(n) if mo.press[k] > 0.999]
    assert len(hold) >= 2
    tips = list(mo.contact_tips)
    local = [(hand.keypoints(mo.theta[k])[tips] - mo.object_t[k]) @ mo.object_R[k] for k in hold]
    assert np.abs(local[0] - local[-1]).max() < 1e-3
    lo, hi = HandModel.limits()
    assert np.all(mo.theta[:, 6:] >= lo[6:] - 1e-12) and np.all(mo.theta[:, 6:] <= hi[6:] + 1e-12)


N_CAMERAS = 4  # the session's layout, truth and determinism hold camera by camera: 4 are as telling as 10


def _write(out, hand, tiger, seed=0):
    opts = SequenceOptions(form=InteractionForm.POKE, n_frames=3, render=RenderOptions(scale=0.05, seed=seed))
    return write_interaction_sequence(out, make_rig(SynthRigOptions(n_cameras=N_CAMERAS), seed=0), tiger,
                                      options=opts, hand=hand, seed=seed, doll_name="tiger")


@pytest.fixture(scope="module")
def poke_session(hand, tiger, tmp_path_factory):
    """A written 3-frame poke session (frame 1 pressed) and its report, shared by the session and check tests."""
    out = tmp_path_factory.mktemp("poke") / "a"
    return out, _write(out, hand, tiger)


def test_sequence_session_truth_and_determinism(hand, tiger, poke_session, tmp_path, depth_inside):
    a, rep = poke_session
    s = read_session(a)
    assert s.n_frames == 3 and len(s.camera_names) == N_CAMERAS and s.has_truth
    img = s.image(s.camera_names[0], 1)
    assert img.shape[2] == 3 and img.dtype == np.uint8
    truth = a / "truth"
    poses = json.loads((truth / "hand_poses.json").read_text())["hands"][0]["frames"]
    for f in poses:
        np.testing.assert_allclose(f["keypoints"], hand.keypoints(np.array(f["theta"])), atol=1e-9)
    # frame 1 is pressed: the doll is dented, nothing interpenetrates by more than 1 mm either way
    assert rep["frames"][1]["max_displacement_mm"] > 2.0
    obj = json.loads((truth / "object_poses.json").read_text())["frames"]
    for k in range(3):
        d = load_mesh(truth / "object" / f"{k:06d}.ply")
        hm = load_mesh(truth / "hand" / f"{k:06d}.ply")
        R, t = np.array(obj[k]["R"]), np.array(obj[k]["t"])
        world = d.transformed(R, t)
        assert depth_inside(world.vertices, hm) <= 1e-3
        assert depth_inside(hm.vertices, world) <= 1e-3
        np.testing.assert_array_equal(d.faces, tiger.faces)
    masks = sorted((truth / "hand_masks").rglob("*.png"))
    assert len(masks) == 3 * N_CAMERAS
    kp2d = json.loads((a / "kp2d.json").read_text())
    assert kp2d["backend"] == "simulated" and kp2d["model"] == "simulated (honest)" and len(kp2d["frames"]) == 3
    views = kp2d["frames"][1]["views"]
    assert set(views) == set(s.camera_names)  # every camera listed; the honest model may miss the hand in some
    for v in (d for dets in views.values() for d in dets):
        assert len(v["points"]) == 21 and len(v["confidence"]) == 21 and len(set(v["confidence"]) - {0.0}) <= 1
    # same seed, same everything
    _write(tmp_path / "b", hand, tiger)
    for rel in ("truth/hand_poses.json", "truth/contact.json", "kp2d.json", "truth/object/000001.ply",
                f"cams/{s.camera_names[3]}/000001.png"):
        assert (a / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_forearm_is_hand_in_the_masks_but_not_in_the_hand_truth(hand, poke_session):
    """The default world renders a forearm with the hand's instance id: it is in ``hand_masks`` (and never in the
    object's visible ``masks``), is recorded in ``truth/arm``, and is not part of ``truth/hand`` (the model's mesh)."""
    from hmdo_geom.fileio import read_image
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody

    a, _ = poke_session
    truth = a / "truth"
    rig = load_rig(truth / "rig.json")
    renderer = RigRenderer(rig, RenderOptions(scale=1.0, noise_sigma=0.0, shadows=False))
    arm_pixels = 0
    for k in range(3):
        hm, arm = load_mesh(truth / "hand" / f"{k:06d}.ply"), load_mesh(truth / "arm" / f"{k:06d}.ply")
        assert len(hm.vertices) == len(hand.vertices)  # the hand model alone
        # attached at the wrist: the wrist keypoint is inside the arm's end
        wrist = hand.keypoints(np.array(json.loads((truth / "hand_poses.json").read_text())["hands"][0]["frames"][k]
                                        ["theta"]))[0]
        assert np.linalg.norm(arm.vertices - wrist, axis=1).min() < 0.03
        hand_only = renderer.render([SceneBody(mesh=hm, instance_id=2)], frame=k)
        arm_only = renderer.render([SceneBody(mesh=arm, instance_id=2)], frame=k)
        for v_h, v_a in zip(hand_only, arm_only, strict=True):
            written = read_image(truth / "hand_masks" / v_h.camera / f"{k:06d}.png", unchanged=True) > 0
            obj = read_image(truth / "masks" / v_h.camera / f"{k:06d}.png", unchanged=True) > 0
            only_arm = v_a.hand_mask & ~v_h.hand_mask
            assert not np.any(written & obj)
            assert not np.any(written & ~(v_h.hand_mask | v_a.hand_mask))  # nothing else is hand
            arm_pixels += int((written & only_arm).sum())
    assert arm_pixels > 50  # the arm shows as hand in the written masks


def test_synth_check_remeasures_a_written_session(poke_session, tmp_path):
    """``hmdo synth check`` on the shared poke session (a copy: one of its truth frames is then tampered with)."""
    import shutil

    from hmdo_geom.cli import main
    from hmdo_geom.mesh.io import save_mesh

    out = tmp_path / "s"
    shutil.copytree(poke_session[0], out)
    assert main(["synth", "check", str(out), "--json", str(tmp_path / "c.json")]) == 0
    rep = json.loads((tmp_path / "c.json").read_text())
    assert rep["valid"] and [f["free"] for f in rep["frames"]] == [True, False, True]
    # a truth frame tampered with after the fact (the doll dragged 3 mm in the retreat) is caught
    path = out / "truth" / "object" / "000002.ply"
    m = load_mesh(path)
    save_mesh(path, m.copy_with(vertices=m.vertices + [0.0, 0.0, 0.003]))
    assert main(["synth", "check", str(out), "--json", str(tmp_path / "c.json")]) == 1
    rep = json.loads((tmp_path / "c.json").read_text())
    assert [f["ok"] for f in rep["frames"]] == [True, True, False]
    assert any(p.startswith("free:") for p in rep["frames"][2]["problems"])


def test_simulated_detector_noise_matches_configuration(hand, uv_sphere):
    cam = make_rig(seed=0)[0]
    kp = hand.rest_keypoints + np.array([0.0, 0.0, 0.15])
    rng = np.random.default_rng(0)
    # the oracle model's configured noise, outliers and occlusion confidences (the honest model: test_keypoints.py)
    opts = SimulatedDetectorOptions(oracle=True, noise_px=2.0, outlier_rate=0.0)
    res = [detect(cam, kp, [], rng, opts) for _ in range(400)]
    err = np.concatenate([r.points - r.true_points for r in res])
    assert np.abs(err.mean(axis=0)).max() < 0.05
    assert err.std(axis=0) == pytest.approx([2.0, 2.0], rel=0.03)
    conf = np.concatenate([r.confidence for r in res])
    assert conf.mean() == pytest.approx(0.9, abs=0.01)
    # outliers at the configured rate (binomial, 4 sigma)
    opts = SimulatedDetectorOptions(oracle=True, noise_px=2.0, outlier_rate=0.1)
    out = np.concatenate([detect(cam, kp, [], rng, opts).outlier for _ in range(400)])
    assert abs(out.mean() - 0.1) < 4 * np.sqrt(0.1 * 0.9 / out.size)
    # an occluder between the camera and the hand: every keypoint hidden, confidence drops, more noise
    mid = 0.5 * (cam.center + kp.mean(axis=0))
    wall = uv_sphere(0.08, mid)
    opts = SimulatedDetectorOptions(oracle=True, noise_px=2.0, occluded_noise_px=6.0, outlier_rate=0.0)
    occ = [detect(cam, kp, [wall], rng, opts) for _ in range(200)]
    assert all(r.occluded.all() for r in occ)
    assert np.concatenate([r.confidence for r in occ]).mean() == pytest.approx(0.3, abs=0.02)
    err = np.concatenate([r.points - r.true_points for r in occ])
    assert err.std(axis=0) == pytest.approx([6.0, 6.0], rel=0.05)
