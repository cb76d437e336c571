"""The simulated detector's honest model: one score per hand, bias, AR(1) noise, misses, swaps; model names."""

import json

import numpy as np
import pytest

from hmdo_geom.hand.model import HandModel
from hmdo_geom.synth.keypoints import SimulatedDetectorOptions, detect, detect_frame, hand_axes, write_kp2d
from hmdo_geom.synth.rig import make_rig


@pytest.fixture(scope="module")
def scene():
    """A camera of the synthetic rig and the rest hand 15 cm in front of the workspace centre."""
    cam = make_rig(seed=0)[0]
    kp = HandModel.build("right").rest_keypoints + np.array([0.0, 0.0, 0.15])
    return cam, kp


def _plain(**kw) -> SimulatedDetectorOptions:
    """The honest model without misses, swaps, tail or per-hand difficulty (one component at a time)."""
    base = {"miss_rate": 0.0, "miss_occluded_slope": 0.0, "swap_rate": 0.0, "tail_rate": 0.0,
            "hand_log_spread": 0.0, "temporal_rho": 0.0}
    return SimulatedDetectorOptions(**{**base, **kw})


def test_default_is_honest_and_named(tmp_path):
    o = SimulatedDetectorOptions()
    assert not o.oracle and o.model == "simulated (honest)"
    assert SimulatedDetectorOptions(oracle=True).model == "simulated (oracle)"
    doc = json.loads(write_kp2d(tmp_path / "kp2d.json", [], options=o, seed=1).read_text())
    assert doc["model"] == "simulated (honest)" and doc["backend"] == "simulated"
    with pytest.raises(ValueError, match="temporal_rho"):
        SimulatedDetectorOptions(temporal_rho=1.0)
    with pytest.raises(ValueError, match="bias_rel"):
        SimulatedDetectorOptions(bias_rel=((0.0, 0.0),))


def test_one_score_per_hand_that_says_nothing_about_hidden_keypoints(scene, uv_sphere):
    cam, kp = scene
    rng = np.random.default_rng(0)
    o = SimulatedDetectorOptions(miss_rate=0.0, miss_occluded_slope=0.0)
    far = kp.copy()
    far[20] = (5.0, 0.0, 0.0)  # outside the image: confidence 0, as the real backend
    dets = [detect(cam, far, [], rng, o) for _ in range(50)]
    for d in dets:
        assert d.detected and np.all(d.confidence[:20] == d.score) and d.confidence[20] == 0.0
    lo, hi = o.score_range
    scores = np.array([d.score for d in dets])
    assert lo <= scores.min() and scores.max() <= hi and scores.std() > 0  # drawn, not constant
    # hide the index finger (keypoints 5-8) behind a small ball: their confidence is the hand's, like the rest
    m = kp[5:9].mean(axis=0)
    ball = uv_sphere(0.012, m + 0.03 * (cam.center - m) / np.linalg.norm(cam.center - m))
    d = detect(cam, kp, [ball], rng, o)
    assert d.occluded.any() and not d.occluded.all()
    assert np.ptp(d.confidence) == 0.0


def test_bias_and_spread_in_the_hand_frame(scene):
    cam, kp = scene
    bias = np.zeros((21, 2))
    bias[8] = (0.05, -0.02)  # index tip pulled along the hand's axis, and across it
    o = _plain(bias_rel=tuple(map(tuple, bias)), spread_rel=(0.01,) * 21)
    rng = np.random.default_rng(1)
    dets = [detect(cam, kp, [], rng, o) for _ in range(400)]
    uv = dets[0].true_points
    box = float(np.max(np.ptp(uv, axis=0)))
    err = np.stack([(d.points - d.true_points) @ hand_axes(uv).T / box for d in dets])  # (400, 21, 2)
    se = 0.01 / np.sqrt(400)
    np.testing.assert_allclose(err[:, 8].mean(axis=0), bias[8], atol=5 * se)
    np.testing.assert_allclose(err[:, 0].mean(axis=0), 0.0, atol=5 * se)
    assert err[:, :, 0].std(axis=0).mean() == pytest.approx(0.01, rel=0.05)


def test_noise_is_ar1_across_frames(scene):
    cam, kp = scene
    o = _plain(temporal_rho=0.8, bias_rel=((0.0, 0.0),) * 21)
    rng = np.random.default_rng(2)
    prev, errs = None, []
    for _ in range(400):
        prev = detect(cam, kp, [], rng, o, previous=prev)
        errs.append((prev.points - prev.true_points).ravel())
    e = np.stack(errs)
    lag1 = np.corrcoef(e[:-1].ravel(), e[1:].ravel())[0, 1]
    assert lag1 == pytest.approx(0.8, abs=0.05)
    # without the previous frame the draws are independent
    indep = np.stack([(d.points - d.true_points).ravel() for d in (detect(cam, kp, [], rng, o) for _ in range(400))])
    assert abs(np.corrcoef(indep[:-1].ravel(), indep[1:].ravel())[0, 1]) < 0.05


def test_misses_grow_with_occlusion_and_swaps_relabel(scene, uv_sphere):
    cam, kp = scene
    rng = np.random.default_rng(3)
    o = _plain(miss_rate=0.3, miss_occluded_slope=0.7, swap_rate=0.2)
    clear = [detect(cam, kp, [], rng, o) for _ in range(600)]
    miss = np.mean([not d.detected for d in clear])
    assert abs(miss - 0.3) < 4 * np.sqrt(0.3 * 0.7 / 600)
    wall = uv_sphere(0.08, 0.5 * (cam.center + kp.mean(axis=0)))  # hides every keypoint: 0.3 + 0.7 = always
    assert not any(detect(cam, kp, [wall], rng, o).detected for _ in range(50))
    found = [d for d in clear if d.detected]
    swapped = np.mean([d.swapped for d in found])
    assert abs(swapped - 0.2) < 4 * np.sqrt(0.2 * 0.8 / len(found))
    # in the kp2d entries: a missed hand is left out, a swapped one carries the other label
    views, raw = detect_frame([cam], [{"hand": "right", "keypoints": kp, "occluders": []}], rng,
                              _plain(swap_rate=1.0))
    assert [v["hand"] for v in views[cam.name]] == ["left"] and raw[cam.name][0].hand == "right"
    views, _ = detect_frame([cam], [{"hand": "right", "keypoints": kp, "occluders": []}], rng, _plain(miss_rate=1.0))
    assert views[cam.name] == []


def test_small_hands_are_missed(scene):
    cam, kp = scene
    o = _plain(min_box_px=1e4)
    assert not detect(cam, kp, [], np.random.default_rng(4), o).detected
