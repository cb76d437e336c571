"""kp2d.json: round trip, the simulated writer's files, every bad-file case as one clear line."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from hmdo_geom.camera import Camera
from hmdo_geom.hand.kp2d import Keypoints2D, keypoints_from_frames, read_kp2d, write_kp2d


def _kp(seed: int = 0, cameras=("cam_10", "cam_2", "cam_1"), hands=("right", "left")) -> Keypoints2D:
    rng = np.random.default_rng(seed)
    F, V, H = 3, len(cameras), len(hands)
    pts = rng.uniform(0, 500, (F, V, H, 21, 2))
    conf = rng.uniform(0.1, 1.0, (F, V, H, 21))
    pts[0, 1, 0, 4] = np.nan  # one missing keypoint
    pts[1, 2, 1] = np.nan  # one hand missing in one view
    conf[2, 0, 0, 7] = 0.0  # a finite point with zero confidence
    return Keypoints2D(frames=np.array([0, 3, 7]), cameras=cameras, hands=hands, points=pts, confidence=conf,
                       backend="test")


def _doc(**over) -> dict:
    det = {"hand": "right", "points": [[float(i), float(2 * i)] for i in range(21)], "confidence": [0.9] * 21}
    doc = {"schema_version": 1, "backend": "test",
           "frames": [{"frame": 0, "views": {"cam_00": [det], "cam_01": []}},
                      {"frame": 1, "views": {"cam_00": [], "cam_01": [dict(det, hand="left")]}}]}
    doc.update(over)
    return doc


def _write(tmp_path, doc, name="kp2d.json", text=None):
    p = tmp_path / name
    p.write_text(text if text is not None else json.dumps(doc))
    return p


def test_round_trip_keeps_values_order_missing_and_provenance(tmp_path):
    kp = _kp()
    path = write_kp2d(tmp_path / "out" / "kp2d.json", kp, provenance={"tool": "test", "seed": 3})
    back = read_kp2d(path)
    assert back.cameras == ("cam_10", "cam_2", "cam_1")  # file order, never sorted
    assert back.hands == ("right", "left") and back.backend == "test"
    np.testing.assert_array_equal(back.frames, kp.frames)
    np.testing.assert_allclose(back.points, kp.points, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(back.confidence, kp.confidence, rtol=0, atol=1e-12)
    assert np.isnan(back.points[0, 1, 0, 4]).all() and back.confidence[0, 1, 0, 4] == 0.0
    assert np.isnan(back.points[1, 2, 1]).all() and not back.valid[1, 2, 1].any()
    assert not back.valid[2, 0, 0, 7] and np.isfinite(back.points[2, 0, 0, 7]).all()
    doc = json.loads(path.read_text())
    assert doc["provenance"] == {"tool": "test", "seed": 3} and doc["schema_version"] == 1
    assert [d["hand"] for d in doc["frames"][1]["views"]["cam_1"]] == ["right"]  # the wholly missing hand is left out
    assert not list(tmp_path.glob("out/.*"))  # no temporary file left behind


def test_rig_order_and_for_cameras(tmp_path):
    kp = _kp()
    path = write_kp2d(tmp_path / "kp2d.json", kp)
    rig_order = ["cam_1", "cam_2", "cam_10"]
    back = read_kp2d(path, camera_names=rig_order)
    assert back.cameras == tuple(rig_order)
    np.testing.assert_array_equal(back.for_cameras(kp.cameras).points, kp.points)
    sub = kp.for_cameras(["cam_2"])
    assert sub.points.shape == (3, 1, 2, 21, 2)
    with pytest.raises(ValueError, match=r"camera mismatch.*\['cam_7'\]"):
        kp.for_cameras(["cam_2", "cam_7"])
    assert kp.for_frames([7, 0]).frames.tolist() == [0, 7]
    with pytest.raises(ValueError, match="no frame 5"):
        kp.for_frames([5])


def test_rig_keypoint_camera_mismatch_names_both_sides(tmp_path):
    path = _write(tmp_path, _doc())
    with pytest.raises(ValueError) as e:
        read_kp2d(path, camera_names=["cam_00", "cam_02"])
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg
    assert "['cam_01'] in the keypoints are not in the rig" in msg and "['cam_02'] have no keypoints" in msg


def test_simulated_writer_output_is_accepted(tmp_path):
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions, detect_frame
    from hmdo_geom.synth.keypoints import write_kp2d as write_sim

    K = np.array([[400.0, 0, 320], [0, 400, 240], [0, 0, 1]])
    cams = [Camera(name=f"cam_{i}", size_wh=(640, 480), K=K, t=np.array([0.01 * i, 0, 0.5])) for i in range(3)]
    rng = np.random.default_rng(0)
    kps = rng.uniform(-0.05, 0.05, (21, 3))
    kps[20] = (5.0, 0.0, 0.0)  # far outside every image: confidence 0
    opts = SimulatedDetectorOptions(oracle=True, outlier_rate=0.0)  # oracle: every hand found (the format is tested)
    frames = []
    for k in range(2):
        views, _ = detect_frame(cams, [{"hand": "right", "keypoints": kps, "occluders": []}], rng, opts)
        frames.append({"frame": k, "views": views})
    path = write_sim(tmp_path / "kp2d.json", frames, options=opts, seed=0)
    kp = read_kp2d(path, camera_names=[c.name for c in cams])
    assert kp.backend == "simulated" and kp.points.shape == (2, 3, 1, 21, 2)
    np.testing.assert_allclose(kp.points[1, 2, 0], frames[1]["views"]["cam_2"][0]["points"])
    assert np.all(kp.confidence[:, :, 0, 20] == 0) and np.all(kp.confidence[:, :, 0, :20] > 0)


def test_nan_and_inf_points_become_missing_with_a_warning(tmp_path, caplog):
    doc = _doc()
    det = doc["frames"][0]["views"]["cam_00"][0]
    det["points"][3] = [float("nan"), 1.0]
    det["points"][5] = [float("inf"), 2.0]
    det["confidence"][9] = float("nan")
    det["points"][11] = [None, None]  # the writer's missing point: no warning for it
    path = _write(tmp_path, None, text=json.dumps(doc))  # Python's json writes NaN/Infinity literals
    with caplog.at_level(logging.WARNING, logger="hmdo_geom.hand.kp2d"):
        kp = read_kp2d(path)
    assert np.isnan(kp.points[0, 0, 0, [3, 5, 11]]).all()
    assert (kp.confidence[0, 0, 0, [3, 5, 9, 11]] == 0).all()
    assert np.isfinite(kp.points[0, 0, 0, 9]).all()
    assert kp.confidence[0, 0, 0, 0] == pytest.approx(0.9)
    assert any("3 non-finite value(s)" in r.getMessage() for r in caplog.records)


def test_duplicate_side_keeps_the_more_confident_hand(caplog):
    doc = _doc()
    weak = {"hand": "right", "points": [[1.0, 1.0]] * 21, "confidence": [0.2] * 21}
    doc["frames"][0]["views"]["cam_00"].insert(0, weak)
    with caplog.at_level(logging.WARNING, logger="hmdo_geom.hand.kp2d"):
        kp = keypoints_from_frames(doc["frames"], backend="x")
    assert kp.confidence[0, 0, 0, 0] == pytest.approx(0.9)
    assert any("two right hands" in r.getMessage() for r in caplog.records)


def test_hands_and_frames_are_stacked_in_order():
    doc = _doc()
    doc["frames"].reverse()
    kp = keypoints_from_frames(doc["frames"], backend="x")
    assert kp.frames.tolist() == [0, 1] and kp.hands == ("right", "left") and kp.cameras == ("cam_00", "cam_01")
    assert kp.valid[0, kp.cameras.index("cam_00"), 0].all() and not kp.valid[0, :, 1].any()
    assert kp.valid[1, kp.cameras.index("cam_01"), 1].all()


def _bad(doc_edit):
    doc = _doc()
    doc_edit(doc)
    return doc


def _det0(doc):
    return doc["frames"][0]["views"]["cam_00"][0]


BAD = {
    "schema": (lambda d: d.update(schema_version=2), "schema_version: expected 1, got 2"),
    "backend": (lambda d: d.pop("backend"), "backend: expected a backend name"),
    "no frames": (lambda d: d.pop("frames"), "frames: missing field"),
    "empty frames": (lambda d: d.update(frames=[]), "frames: expected at least one frame"),
    "frames type": (lambda d: d.update(frames={"0": {}}), "frames: expected a list"),
    "frame missing": (lambda d: d["frames"][1].pop("frame"), "frames[1].frame: missing field"),
    "frame negative": (lambda d: d["frames"][1].update(frame=-1), "frames[1].frame: expected a non-negative integer"),
    "frame twice": (lambda d: d["frames"][1].update(frame=0), "frames[1].frame: frame 0 appears twice"),
    "views type": (lambda d: d["frames"][0].update(views=[]), "frames[0].views: expected an object"),
    "view type": (lambda d: d["frames"][0]["views"].update(cam_01={}), "frames[0].views.cam_01: expected a list"),
    "hand": (lambda d: _det0(d).update(hand="middle"), "frames[0].views.cam_00[0].hand: expected 'right' or 'left'"),
    "no points": (lambda d: _det0(d).pop("points"), "frames[0].views.cam_00[0].points: missing field"),
    "20 points": (lambda d: _det0(d)["points"].pop(), "points: expected 21 [u, v] pairs, got 20"),
    "pair": (lambda d: _det0(d)["points"].__setitem__(2, [1.0]), "points[2]: expected an [u, v] pair"),
    "number": (lambda d: _det0(d)["points"].__setitem__(2, ["a", 1]), "points[2][0]: expected a number, got 'a'"),
    "20 conf": (lambda d: _det0(d)["confidence"].pop(), "confidence: expected 21 numbers, got 20"),
    "conf range": (lambda d: _det0(d)["confidence"].__setitem__(4, 1.5), "confidence[4]: expected a value in [0, 1]"),
    "hands field": (lambda d: d.update(hands=["both"]), "hands: expected a list of 'right'/'left'"),
    "cameras field": (lambda d: d.update(cameras=["cam_00"]), "cameras: expected the 2 cameras of the frames"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_gives_one_clear_line(tmp_path, case):
    edit, expected = BAD[case]
    path = _write(tmp_path, _bad(edit))
    with pytest.raises(ValueError) as e:
        read_kp2d(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(path)) and expected in msg


def test_not_json_and_missing_file(tmp_path):
    path = _write(tmp_path, None, text="{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_kp2d(path)
    with pytest.raises(ValueError, match="expected a JSON object"):
        read_kp2d(_write(tmp_path, None, name="list.json", text="[]"))
    with pytest.raises(FileNotFoundError, match="absent.json"):
        read_kp2d(tmp_path / "absent.json")


def test_keypoints2d_checks_shapes():
    kp = _kp()
    with pytest.raises(ValueError, match=r"points: expected shape \(3, 3, 2, 21, 2\)"):
        Keypoints2D(frames=kp.frames, cameras=kp.cameras, hands=kp.hands, points=kp.points[..., :1],
                    confidence=kp.confidence, backend="x")
    with pytest.raises(ValueError, match="strictly ascending"):
        Keypoints2D(frames=[0, 0, 1], cameras=kp.cameras, hands=kp.hands, points=kp.points,
                    confidence=kp.confidence, backend="x")
    with pytest.raises(ValueError, match="unique sides"):
        Keypoints2D(frames=kp.frames, cameras=kp.cameras, hands=("right", "right"), points=kp.points,
                    confidence=kp.confidence, backend="x")
    assert not kp.points.flags.writeable
