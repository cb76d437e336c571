"""The tracking driver on tiny synthetic sequences (no images: kp2d.json and ground truth made here)."""

import numpy as np
import pytest

from hmdo_geom.fileio import read_json, write_json
from hmdo_geom.hand.kp2d import Keypoints2D, read_kp2d, write_kp2d
from hmdo_geom.hand.track import TrackOptions, read_track, track_hands
from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.synth.rig import SynthRigOptions, make_rig


@pytest.fixture(scope="module")
def cameras():
    return list(make_rig(SynthRigOptions(n_cameras=4), seed=0).scaled(0.125))


def _motion(model, n, seed=0):
    """θ (n, 28): a slow interpolation between two sampled poses near the workspace centre."""
    rng = np.random.default_rng(seed)
    a, b = model.sample_pose(rng, spread=0.5), model.sample_pose(rng, spread=0.5)
    b[:3] = a[:3] + 0.1
    a[3:6] = np.array([0.0, 0.0, 0.12]) - model.joints[0]
    b[3:6] = a[3:6] + 0.005
    s = np.linspace(0, 1, n)[:, None]
    return (1 - s) * a + s * b


def _keypoints(cameras, models_thetas, n, seed=1, noise_px=0.3):
    """Keypoints2D of ``{side: (model, θ (n, 28))}`` seen by every camera, with small pixel noise."""
    rng = np.random.default_rng(seed)
    sides = tuple(s for s in ("right", "left") if s in models_thetas)
    pts = np.zeros((n, len(cameras), len(sides), 21, 2))
    for h, s in enumerate(sides):
        model, th = models_thetas[s]
        for f in range(n):
            X = model.keypoints(th[f])
            for v, c in enumerate(cameras):
                pts[f, v, h] = c.project(X)[0] + rng.normal(0, noise_px, (21, 2))
    conf = np.full(pts.shape[:-1], 0.9)
    return Keypoints2D(frames=np.arange(n), cameras=tuple(c.name for c in cameras), hands=sides, points=pts,
                       confidence=conf, backend="test")


def test_track_flags_hidden_frame_and_resumes(right_hand, cameras, tmp_path):
    n = 4
    th = _motion(right_hand, n)
    kp = _keypoints(cameras, {"right": (right_hand, th)}, n)
    conf = kp.confidence.copy()
    conf[2, 1:] = 0.1  # frame 2: the hand is confidently seen by one view only
    kp = Keypoints2D(frames=kp.frames, cameras=kp.cameras, hands=kp.hands, points=kp.points, confidence=conf,
                     backend="test")
    out = tmp_path / "seq"
    opts = TrackOptions(smooth=False)
    res = track_hands(cameras, kp, out, model=right_hand, fps=110.0, options=opts)
    assert res.hands["right"]["tracked"] == 3 and res.hands["right"]["held"] == 1
    tr = read_track(out)["right"]
    assert tr["status"] == ["tracked", "tracked", "held", "tracked"]
    assert tr["flags"][2] == ["hidden"] and tr["flags"][0] == []
    truth = np.stack([right_hand.keypoints(t) for t in th])
    err = np.linalg.norm(tr["keypoints"] - truth, axis=2)
    # 4 views at 256×192 (f ≈ 290 px, 0.75 m: 0.3 px ≈ 0.8 mm per view): millimetre-level fits
    assert np.max(err[[0, 1, 3]]) < 3e-3, err.max(axis=1)
    # the held frame repeats the previous pose, and says so
    np.testing.assert_allclose(tr["theta"][2], tr["theta"][1])
    mesh = load_mesh(out / "hand" / "000002.ply")
    np.testing.assert_allclose(mesh.vertices, right_hand.skin(tr["theta"][1]), atol=1e-6)
    assert len(mesh.vertices) == len(right_hand.vertices)
    rep = read_json(out / "reports" / "hand.json")
    assert [r["status"] for r in rep["frames"]] == tr["status"]
    assert (out / "hand" / "manifest.json").is_file()

    # rerun: everything is kept; a rerun of a sub-range keeps the other frames' entries too
    res2 = track_hands(cameras, kp, out, model=right_hand, fps=110.0, options=opts)
    assert res2.hands["right"]["resumed"] == n
    res3 = track_hands(cameras, kp, out, model=right_hand, fps=110.0, options=opts, frames=[1, 2])
    assert res3.hands["right"]["frames"] == 2 and res3.hands["right"]["resumed"] == 2
    assert read_track(out)["right"]["frames"].tolist() == [0, 1, 2, 3]


def test_track_resume_carries_filter_state(right_hand, cameras, tmp_path):
    n = 4
    th = _motion(right_hand, n, seed=3)
    kp = _keypoints(cameras, {"right": (right_hand, th)}, n, noise_px=1.0)
    out = tmp_path / "seq"
    track_hands(cameras, kp, out, model=right_hand, fps=110.0)
    full = read_track(out)["right"]
    (out / "hand" / "000003.ply").unlink()  # as if the run had stopped after frame 2
    res = track_hands(cameras, kp, out, model=right_hand, fps=110.0)
    assert res.hands["right"]["resumed"] == 3
    again = read_track(out)["right"]
    np.testing.assert_allclose(again["theta"][3], full["theta"][3], atol=1e-9)
    # the smoothed pose differs from the raw fit: the filter really ran with its history
    raw = read_json(out / "hand" / "track.json")["hands"][0]["frames"][3]["theta_raw"]
    assert np.max(np.abs(np.array(raw) - again["theta"][3])) > 1e-6
    # new detections for frame 2: frames 2 and 3 are recomputed, 0 and 1 kept
    pts = kp.points.copy()
    pts[2] += 0.5
    kp2 = Keypoints2D(frames=kp.frames, cameras=kp.cameras, hands=kp.hands, points=pts, confidence=kp.confidence,
                      backend="test")
    res = track_hands(cameras, kp2, out, model=right_hand, fps=110.0)
    assert res.hands["right"]["resumed"] == 2 and res.hands["right"]["tracked"] == 4


def test_track_nan_keypoint_file(right_hand, cameras, tmp_path):
    """NaN coordinates in kp2d.json (frames 0 and 2) are read as missing: frame 0 is skipped, 2 held."""
    n = 3
    th = _motion(right_hand, n, seed=4)
    kp = _keypoints(cameras, {"right": (right_hand, th)}, n)
    path = tmp_path / "kp2d.json"
    write_kp2d(path, kp)
    doc = read_json(path)
    for f in (0, 2):
        for dets in doc["frames"][f]["views"].values():
            dets[0]["points"] = [[float("nan"), float("nan")]] * 21
    write_json(path, doc)  # Python's json writes NaN literals
    kp2 = read_kp2d(path, camera_names=[c.name for c in cameras])
    res = track_hands(cameras, kp2, tmp_path / "seq", model=right_hand, fps=110.0, options=TrackOptions(smooth=False))
    tr = read_track(tmp_path / "seq")["right"]
    assert tr["status"] == ["skipped", "tracked", "held"]
    assert "hidden" in tr["flags"][0] and "hidden" in tr["flags"][2]
    assert not (tmp_path / "seq" / "hand" / "000000.ply").exists()
    assert np.all(np.isnan(tr["theta"][0])) and np.all(np.isfinite(tr["theta"][2]))
    assert res.hands["right"]["flags"]["hidden"] == 2


def test_track_two_hands(right_hand, cameras, tmp_path):
    left = right_hand.mirrored()
    n = 2
    thr = _motion(right_hand, n, seed=5)
    thl = _motion(left, n, seed=6)
    thl[:, 3:6] += np.array([0.0, 0.15, 0.0])
    kp = _keypoints(cameras, {"right": (right_hand, thr), "left": (left, thl)}, n)
    out = tmp_path / "seq"
    track_hands(cameras, kp, out, model=right_hand, fps=110.0, options=TrackOptions(smooth=False))
    tr = read_track(out)
    assert set(tr) == {"right", "left"}
    for side, model, th in (("right", right_hand, thr), ("left", left, thl)):
        truth = np.stack([model.keypoints(t) for t in th])
        assert np.max(np.linalg.norm(tr[side]["keypoints"] - truth, axis=2)) < 3e-3
        assert (out / "hand" / f"000001_{side}.ply").is_file()
    assert not (out / "hand" / "000001.ply").exists()


def test_track_rejects_camera_mismatch(right_hand, cameras, tmp_path):
    kp = _keypoints(cameras, {"right": (right_hand, _motion(right_hand, 1))}, 1)
    with pytest.raises(ValueError, match="camera mismatch"):
        track_hands(cameras[::-1], kp, tmp_path / "seq", model=right_hand)


def test_track_flags_inconsistent_views(right_hand, cameras, tmp_path):
    """Frame 1's keypoint labels are shuffled differently in every view: no consistent hand, a flag, a hold."""
    n = 3
    th = _motion(right_hand, n, seed=8)
    kp = _keypoints(cameras, {"right": (right_hand, th)}, n)
    rng = np.random.default_rng(0)
    pts = kp.points.copy()
    for v in range(len(cameras)):
        pts[1, v, 0] = pts[1, v, 0, rng.permutation(21)]
    kp = Keypoints2D(frames=kp.frames, cameras=kp.cameras, hands=kp.hands, points=pts, confidence=kp.confidence,
                     backend="test")
    track_hands(cameras, kp, tmp_path / "seq", model=right_hand, fps=110.0, options=TrackOptions(smooth=False))
    tr = read_track(tmp_path / "seq")["right"]
    assert tr["status"] == ["tracked", "held", "tracked"]
    assert tr["flags"][1] and set(tr["flags"][1]) <= {"missing_keypoints", "high_reprojection"}
    np.testing.assert_allclose(tr["theta"][1], tr["theta"][0])
