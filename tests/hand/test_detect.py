"""Keypoint backends: the image-backend loop, MediaPipe conventions, OpenPose/MMPose import, the simulated
detector on a tiny synthetic session, and ``hmdo hand detect``."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from hmdo_geom.dataset import SessionManifest, write_session_manifest
from hmdo_geom.fileio import write_json, write_png
from hmdo_geom.hand.detect import (
    DuplicatePolicy,
    FileFormat,
    FileImportOptions,
    HandDetection,
    KeypointBackend,
    detect_images,
    detect_session,
    import_keypoints,
    mediapipe_available,
    select_hands,
)
from hmdo_geom.hand.detect.file_backend import (
    NAME_TO_INDEX,
    ORDER_INDEX,
    KeypointOrder,
    guess_format,
    order_from_names,
    to_project_order,
)
from hmdo_geom.hand.detect.mediapipe_backend import landmarks_to_pixels, side_from_mediapipe
from hmdo_geom.hand.kp2d import read_kp2d, write_kp2d

RNG = np.random.default_rng(5)
PROJECT = RNG.uniform(10, 300, (21, 2))  # a hand in the project order


def _session(root, cameras=("cam_00", "cam_01", "cam_02"), n_frames=2, size=(16, 12)):
    for i, cam in enumerate(cameras):
        for k in range(n_frames):
            write_png(root / "cams" / cam / f"{k:06d}.png", np.full((size[1], size[0], 3), 10 * k + i, np.uint8))
    write_session_manifest(root, SessionManifest(rig_name="test", fps=110.0, n_frames=n_frames,
                                                 cameras=[{"name": c, "serial": ""} for c in cameras]))
    return root


class ColourBackend(KeypointBackend):
    """Finds a right hand at (value, value) in every image; in images of value 1 also a left hand and a
    weaker second right hand."""

    name = "colour"

    def detect(self, image):
        v = float(image[0, 0, 0])
        dets = [HandDetection(hand="right", points=np.full((21, 2), v), confidence=np.full(21, 0.9), score=0.9)]
        if v == 1:
            dets += [HandDetection(hand="right", points=np.full((21, 2), -1.0), confidence=np.full(21, 0.4),
                                   score=0.4),
                     HandDetection(hand="left", points=np.full((21, 2), 50.0), confidence=np.full(21, 0.8),
                                   score=0.8)]
        return dets


def test_detect_images_stacks_frames_cameras_and_sides(tmp_path):
    from hmdo_geom.dataset import read_session

    session = read_session(_session(tmp_path / "s"))
    seen = []
    kp = detect_images(ColourBackend(), session, progress=lambda d, t: seen.append((d, t)))
    assert kp.backend == "colour" and kp.cameras == ("cam_00", "cam_01", "cam_02") and kp.hands == ("right", "left")
    assert kp.points.shape == (2, 3, 2, 21, 2) and seen[-1] == (6, 6)
    for k in range(2):
        for i in range(3):
            np.testing.assert_array_equal(kp.points[k, i, 0], 10 * k + i)  # the stronger right hand
    assert kp.valid[0, 1, 1].all() and not kp.valid[0, 0, 1].any() and not kp.valid[1, :, 1].any()
    one = detect_images(ColourBackend(), session, frames=[1], cameras=["cam_02"])
    assert one.frames.tolist() == [1] and one.cameras == ("cam_02",) and one.hands == ("right",)
    with pytest.raises(ValueError, match="not in the session"):
        detect_images(ColourBackend(), session, cameras=["cam_09"])


def test_select_hands_policies():
    def det(side, score):
        return HandDetection(hand=side, points=np.zeros((21, 2)), confidence=np.full(21, score), score=score)

    dets = [det("right", 0.6), det("right", 0.9)]
    drop = select_hands(dets, DuplicatePolicy.DROP)
    assert list(drop) == ["right"] and drop["right"].score == 0.9
    rel = select_hands(dets + [det("right", 0.3)], "relabel")
    assert rel["right"].score == 0.9 and rel["left"].score == 0.6 and len(rel) == 2
    with pytest.raises(ValueError, match="expected shape \\(21, 2\\)"):
        HandDetection(hand="right", points=np.zeros((20, 2)), confidence=np.zeros(21))
    d = HandDetection(hand="left", points=np.full((21, 2), np.nan), confidence=np.ones(21))
    assert (d.confidence == 0).all()


def test_mediapipe_conventions():
    assert side_from_mediapipe("Left") == "right" and side_from_mediapipe("Right") == "left"
    assert side_from_mediapipe("Left", mirrored=True) == "left"
    with pytest.raises(ValueError, match="handedness"):
        side_from_mediapipe("Both")
    # the centre of the top-left pixel (normalised 0.5 / W) is OpenCV's (0, 0); the far corner is W - 0.5
    np.testing.assert_allclose(landmarks_to_pixels(np.array([[0.5 / 640, 0.5 / 480], [1.0, 1.0]]), (640, 480)),
                               [[0.0, 0.0], [639.5, 479.5]])


@pytest.mark.skipif(not mediapipe_available(), reason="mediapipe is not installed (make detect)")
def test_mediapipe_finds_no_hand_in_a_blank_image():
    from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend

    with MediaPipeBackend() as b:
        assert b.detect(np.full((120, 160, 3), 127, np.uint8)) == []
        assert b.config()["api"] == "solutions.hands"
        with pytest.raises(ValueError, match=r"expected an \(H, W, 3\) uint8"):
            b.detect(np.zeros((10, 10), np.uint8))


# -- file backends --------------------------------------------------------------------------------
def _flat(points, conf):
    return np.column_stack([points, conf]).reshape(-1).tolist()


def _openpose(root, cameras=("cam_00", "cam_01", "cam_02")):
    conf = np.full(21, 0.8)
    conf_weak = np.full(21, 0.3)
    for cam in cameras:
        for k in range(2):
            right = _flat(PROJECT + k, conf)
            right[3 * 7: 3 * 7 + 3] = [0.0, 0.0, 0.0]  # keypoint 7 not found
            people = [{"pose_keypoints_2d": [], "hand_right_keypoints_2d": right,
                       "hand_left_keypoints_2d": [0.0] * 63},
                      {"hand_right_keypoints_2d": _flat(PROJECT * 0 + 5, conf_weak),
                       "hand_left_keypoints_2d": _flat(PROJECT + 100, conf)}]
            write_json(root / cam / f"clip_{k:012d}_keypoints.json", {"version": 1.3, "people": people})
    return root


def test_openpose_import(tmp_path):
    src = _openpose(tmp_path / "op")
    assert guess_format(src) is FileFormat.OPENPOSE
    kp = import_keypoints(FileImportOptions(source=src), camera_names=["cam_02", "cam_00", "cam_01"])
    assert kp.backend == "file:openpose" and kp.cameras == ("cam_02", "cam_00", "cam_01")
    assert kp.hands == ("right", "left") and kp.frames.tolist() == [0, 1]
    np.testing.assert_allclose(np.delete(kp.points[1, 0, 0], 7, axis=0), np.delete(PROJECT + 1, 7, axis=0))
    assert np.isnan(kp.points[:, :, 0, 7]).all() and (kp.confidence[:, :, 0, 7] == 0).all()
    np.testing.assert_allclose(kp.points[0, 2, 1], PROJECT + 100)  # the left hand of the second person
    with pytest.raises(ValueError, match=r"camera mismatch.*\['cam_03'\] have no keypoints"):
        import_keypoints(FileImportOptions(source=src), camera_names=["cam_00", "cam_01", "cam_02", "cam_03"])


def test_openpose_camera_order_without_a_rig_is_natural(tmp_path):
    kp = import_keypoints(FileImportOptions(source=_openpose(tmp_path / "op", cameras=("cam_10", "cam_2", "cam_1"))))
    assert kp.cameras == ("cam_1", "cam_2", "cam_10")


def test_openpose_bad_triplets_name_the_file(tmp_path):
    src = _openpose(tmp_path / "op")
    bad = src / "cam_01" / "clip_000000000001_keypoints.json"
    doc = json.loads(bad.read_text())
    doc["people"][0]["hand_right_keypoints_2d"] = [1.0] * 60
    bad.write_text(json.dumps(doc))
    with pytest.raises(ValueError) as e:
        import_keypoints(FileImportOptions(source=src, format="openpose"))
    msg = str(e.value)
    assert "\n" not in msg and str(bad) in msg and "expected 63 numbers (21 x, y, c triplets), got 60" in msg


RHD_NAMES = ["wrist"] + [f"{f}{j}" for f in ("thumb", "forefinger", "middle_finger", "ring_finger", "pinky_finger")
                         for j in (4, 3, 2, 1)]


def test_order_tables():
    np.testing.assert_array_equal(order_from_names(RHD_NAMES), ORDER_INDEX[KeypointOrder.RHD])
    rhd = ORDER_INDEX[KeypointOrder.RHD]
    assert rhd[4] == 1 and rhd[1] == 4 and rhd[8] == 5 and rhd[20] == 17  # project thumb tip ← file slot 1
    inter = ORDER_INDEX[KeypointOrder.INTERHAND]
    assert inter[0] == 20 and inter[4] == 0 and inter[1] == 3
    for idx in ORDER_INDEX.values():
        assert sorted(idx) == list(range(21))
    assert NAME_TO_INDEX["thumb_cmc"] == 1 and NAME_TO_INDEX["pinky_finger4"] == 20
    with pytest.raises(ValueError, match="unknown hand keypoint names"):
        order_from_names(["wrist"] * 20 + ["elbow"])
    np.testing.assert_array_equal(to_project_order(PROJECT[rhd], "rhd"), PROJECT)


def test_mmpose_import_video_and_image_results(tmp_path):
    src = tmp_path / "mm"
    file_pts = PROJECT[ORDER_INDEX[KeypointOrder.RHD]]  # an RHD model's output: tips first
    scores = np.linspace(0.5, 1.0, 21)
    write_json(src / "cam_00.json", {
        "meta_info": {"dataset_name": "rhd2d", "keypoint_id2name": {str(i): n for i, n in enumerate(RHD_NAMES)}},
        "instance_info": [{"frame_id": k + 1, "instances": [{"keypoints": (file_pts + k).tolist(),
                                                             "keypoint_scores": scores[ORDER_INDEX["rhd"]].tolist(),
                                                             "bbox": [[0, 0, 1, 1]], "bbox_score": 1.0}]}
                          for k in range(2)]})
    wb = np.zeros((133, 2))
    wb[91:112] = PROJECT + 7  # COCO-WholeBody left hand
    wb_scores = np.zeros(133)
    wb_scores[91:112] = 0.7
    write_json(src / "cam_01" / "000000.json", [{"keypoints": wb.tolist(), "keypoint_scores": wb_scores.tolist()}])
    write_json(src / "cam_01" / "000001.json", {"predictions": [[{"keypoints": PROJECT.tolist(),
                                                                  "keypoint_scores": [0.9] * 21,
                                                                  "hand_type": "left"}]]})
    assert guess_format(src) is FileFormat.MMPOSE
    kp = import_keypoints(FileImportOptions(source=src, format="mmpose"), camera_names=["cam_00", "cam_01"])
    assert kp.backend == "file:mmpose" and kp.frames.tolist() == [0, 1] and kp.hands == ("right", "left")
    np.testing.assert_allclose(kp.points[1, 0, 0], PROJECT + 1)  # reordered by the meta names, frame_id 2 → 1
    np.testing.assert_allclose(kp.confidence[0, 0, 0], scores)
    np.testing.assert_allclose(kp.points[0, 1, 1], PROJECT + 7)
    np.testing.assert_allclose(kp.points[1, 1, 1], PROJECT)
    assert not kp.valid[:, 1, 0].any()
    bad = src / "cam_01" / "000001.json"
    bad.write_text(json.dumps([{"keypoints": PROJECT[:17].tolist(), "keypoint_scores": [0.9] * 17}]))
    with pytest.raises(ValueError, match="expected 21 \\(hand\\) or 133 \\(COCO-WholeBody\\) keypoints, got 17"):
        import_keypoints(FileImportOptions(source=src, format="mmpose"))


def test_detect_session_file_backend_checks_cameras_and_frames(tmp_path):
    root = _session(tmp_path / "s")
    kp = detect_session(root, backend="file", options=FileImportOptions(source=_openpose(tmp_path / "op")))
    assert kp.cameras == ("cam_00", "cam_01", "cam_02")
    with pytest.raises(ValueError, match="expected FileImportOptions"):
        detect_session(root, backend="file")
    with pytest.raises(ValueError, match="simulate_session_keypoints"):
        detect_session(root, backend="simulated")
    write_kp2d(tmp_path / "far.json", kp.for_frames([1]).__class__(
        frames=[5], cameras=kp.cameras, hands=kp.hands, points=kp.points[:1], confidence=kp.confidence[:1],
        backend="x"))
    with pytest.raises(ValueError, match="frame 5 is beyond the session's 2 frames"):
        detect_session(root, backend="file", options=FileImportOptions(source=tmp_path / "far.json"))


# -- simulated ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def synth_session(tmp_path_factory):
    """A tiny synthetic session written directly: 4 cameras at scale 0.125, 2 frames, 21 keypoints near the
    workspace centre whose little finger (17–20) lies inside a 3 cm ball (the 'doll'): hidden in every view."""
    from hmdo_geom.mesh.io import save_mesh
    from hmdo_geom.mesh.primitives import icosphere
    from hmdo_geom.rig import save_rig
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    root = tmp_path_factory.mktemp("synth") / "session"
    rig = make_rig(SynthRigOptions(n_cameras=4), seed=0).scaled(0.125)
    truth = root / "truth"
    save_rig(truth / "rig.json", rig)
    rng = np.random.default_rng(0)
    centre = np.array([0.0, 0.0, 0.15])
    frames, poses = [], []
    for k in range(2):
        kp = centre + rng.uniform(-0.05, 0.05, (21, 3))
        ball = centre + np.array([0.08, 0.0, 0.0 + 0.01 * k])
        kp[17:21] = ball + rng.uniform(-0.008, 0.008, (4, 3))
        kp[:17] += np.where(np.linalg.norm(kp[:17] - ball, axis=1, keepdims=True) < 0.04, -0.05, 0.0)
        frames.append({"frame": k, "keypoints": kp})
        poses.append({"frame": k, "R": np.eye(3), "t": ball})
        save_mesh(truth / "object" / f"{k:06d}.ply", icosphere(0.03, 2))
    write_json(truth / "hand_poses.json", {"hands": [{"hand": "right", "frames": frames}]})
    write_json(truth / "object_poses.json", {"frame_of": "world_from_object", "units": "metres", "frames": poses})
    _session(root, cameras=tuple(rig.names), n_frames=2)
    return root, rig, np.stack([f["keypoints"] for f in frames]), np.stack([p["t"] for p in poses])


def test_simulated_backend_noise_occlusion_and_seed(synth_session):
    from hmdo_geom.mesh.primitives import icosphere
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions, occlusion, simulate_session_keypoints

    root, rig, truth_kp, centres = synth_session
    # the oracle model: this test checks its configured pixel noise and occlusion-flagging confidences (the
    # honest model misses hands and gives one score per hand; tests/synth/test_keypoints.py covers it)
    opts = SimulatedDetectorOptions(oracle=True, noise_px=2.0, occluded_noise_px=6.0, outlier_rate=0.0)
    kp = simulate_session_keypoints(root, opts, seed=3)
    assert kp.backend == "simulated" and kp.cameras == tuple(rig.names) and kp.points.shape == (2, 4, 1, 21, 2)
    again = simulate_session_keypoints(root, opts, seed=3)
    np.testing.assert_array_equal(again.points, kp.points)
    other = simulate_session_keypoints(root, opts, seed=4)
    assert not np.allclose(other.points, kp.points)
    true_uv = np.stack([rig.project(truth_kp[k])[0] for k in range(2)])  # (F, V, 21, 2)
    err = kp.points[:, :, 0] - true_uv
    seen = kp.confidence[:, :, 0] > 0
    assert seen[:, :, :17].mean() > 0.9  # the hand is in view
    ball = [icosphere(0.03, 2).transformed(np.eye(3), centres[k]) for k in range(2)]
    hidden = np.stack([np.stack([occlusion(cam, truth_kp[k], [ball[k]]) for cam in rig]) for k in range(2)])
    assert hidden[:, :, 17:].all()  # inside the ball: hidden in every view
    assert 0.5 < (~hidden[:, :, :17]).mean()
    vis = err[seen & ~hidden]
    assert 1.6 < vis.std() < 2.4  # noise_px per axis, a few hundred samples
    occ = err[seen & hidden]
    assert 4.5 < occ.std() < 7.5
    assert kp.confidence[:, :, 0][seen & hidden].mean() < 0.45
    assert kp.confidence[:, :, 0][seen & ~hidden].mean() > 0.8


def test_simulated_backend_two_hands_occlude_each_other(tmp_path, synth_session):
    """Two hands, no doll: the left hand's mesh (a ball) encloses four right-hand keypoints, which are then
    hidden in every view; the left hand's own keypoints are not."""
    from hmdo_geom.mesh.io import save_mesh
    from hmdo_geom.mesh.primitives import icosphere
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions, simulate_session_keypoints

    _, rig, truth_kp, _ = synth_session
    truth = tmp_path / "s" / "truth"
    truth.mkdir(parents=True)
    (truth / "rig.json").write_text((synth_session[0] / "truth" / "rig.json").read_text())
    right = truth_kp[0].copy()
    left = right + np.array([0.0, 0.10, 0.0])
    centre = left[:4].mean(axis=0)
    right[:4] = centre + np.random.default_rng(1).uniform(-0.005, 0.005, (4, 3))
    save_mesh(truth / "hand" / "000000_left.ply", icosphere(0.025, 2, center=tuple(centre)))
    save_mesh(truth / "hand" / "000000_right.ply", icosphere(0.01, 1, center=(0.0, -0.3, 0.0)))
    left[:4] += np.array([0.0, 0.05, 0.0])  # the left hand's own keypoints stay clear of its ball
    write_json(truth / "hand_poses.json", {"hands": [{"hand": "left", "frames": [{"frame": 0, "keypoints": left}]},
                                                     {"hand": "right", "frames": [{"frame": 0, "keypoints": right}]}]})
    # the oracle model: occlusion shows only in its confidences (the honest model's are per hand)
    kp = simulate_session_keypoints(tmp_path / "s", SimulatedDetectorOptions(oracle=True, outlier_rate=0.0), seed=0)
    assert kp.hands == ("right", "left") and kp.points.shape == (1, 4, 2, 21, 2)
    conf = kp.confidence[0]
    seen = conf > 0
    assert conf[:, 0, :4][seen[:, 0, :4]].max() < 0.7  # hidden by the left hand
    assert conf[:, 1][seen[:, 1]].mean() > 0.8


def test_simulated_backend_needs_truth(tmp_path):
    from hmdo_geom.synth.keypoints import simulate_session_keypoints

    with pytest.raises(FileNotFoundError, match="no ground truth folder"):
        simulate_session_keypoints(_session(tmp_path / "s"))


# -- CLI ------------------------------------------------------------------------------------------
@pytest.fixture()
def hmdo(monkeypatch):
    """``hmdo_geom.cli.main`` with a parser holding only ``hmdo hand detect``."""
    import hmdo_geom.cli as cli
    from hmdo_geom.hand.detect_cli import register_detect

    def build_parser():
        p = argparse.ArgumentParser(prog="hmdo")
        p.add_argument("-v", "--verbose", action="count", default=0)
        p.add_argument("-q", "--quiet", action="store_true")
        groups = p.add_subparsers(dest="group")
        groups.required = True
        register_detect(cli.add_group(groups, "hand", help="hand", description="hand", examples=["x"]))
        return p

    monkeypatch.setattr(cli, "build_parser", build_parser)
    return cli.main


def test_cli_simulated_and_file(hmdo, synth_session, tmp_path, capsys):
    root, rig, _, _ = synth_session
    out = tmp_path / "kp2d.json"
    assert hmdo(["-q", "hand", "detect", str(root), "--backend", "simulated", "--oracle", "--noise-px", "3",
                 "--outlier-rate", "0.1", "--seed", "7", "--out", str(out)]) == 0
    kp = read_kp2d(out, camera_names=rig.names)
    doc = json.loads(out.read_text())
    assert doc["provenance"]["seed"] == 7 and doc["provenance"]["config"]["noise_px"] == 3.0
    assert doc["provenance"]["config"]["model"] == "simulated (oracle)"
    out2 = tmp_path / "copy.json"
    assert hmdo(["-q", "hand", "detect", str(root), "--backend", "file", "--source", str(out),
                 "--out", str(out2)]) == 0
    np.testing.assert_array_equal(read_kp2d(out2).points, kp.points)


@pytest.mark.parametrize("case", ["no source", "bad file", "mismatch", "no session", "no truth", "source+mp"])
def test_cli_bad_input_exits_2_with_one_line(hmdo, tmp_path, capsys, case):
    root = _session(tmp_path / "s")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema_version": 1, "backend": "x", "frames": [
        {"frame": 0, "views": {"cam_00": [{"hand": "right", "points": [[0, 0]] * 20, "confidence": [1] * 21}]}}]}))
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"schema_version": 1, "backend": "x",
                                 "frames": [{"frame": 0, "views": {"cam_07": []}}]}))
    args, expected = {
        "no source": (["--backend", "file"], "--source: required"),
        "bad file": (["--backend", "file", "--source", str(bad)], "points: expected 21 [u, v] pairs, got 20"),
        "mismatch": (["--backend", "file", "--source", str(other)], "rig/keypoint camera mismatch"),
        "no session": (["--backend", "simulated"], "no such session folder"),
        "no truth": (["--backend", "simulated"], "needs a synthetic session with truth/"),
        "source+mp": (["--backend", "mediapipe", "--source", str(bad)], "only for --backend file"),
    }[case]
    session = str(tmp_path / "absent") if case == "no session" else str(root)
    capsys.readouterr()
    assert hmdo(["-q", "hand", "detect", session, *args, "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hmdo: error:") and "\n" not in err and expected in err
    assert not (tmp_path / "o.json").exists()


def test_cli_help_has_an_example(hmdo, capsys):
    with pytest.raises(SystemExit) as e:
        hmdo(["hand", "detect", "--help"])
    assert e.value.code == 0
    assert "example:" in capsys.readouterr().out
