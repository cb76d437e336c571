"""One-Euro smoothing of θ: constant signals, noise reduction, state round trip, rotvec continuity, gaps."""

import json

import numpy as np
import pytest

from hmdo_geom.hand.smooth import OneEuroFilter, OneEuroOptions, nearest_rotvec, smooth_sequence
from hmdo_geom.transforms import rotvec_to_matrix

FPS = 110.0


def test_constant_signal_passes_unchanged():
    x = np.tile(np.array([0.3, -1.2, 0.5, 0.01, 0.02, 0.4, 0.7]), (50, 1))
    out = smooth_sequence(x, FPS, OneEuroOptions.for_hand_pose(7))
    assert np.max(np.abs(out - x)) < 1e-12


def test_noise_reduced_on_slow_sinusoid():
    rng = np.random.default_rng(0)
    t = np.arange(440) / FPS  # 4 s
    clean = np.stack([0.5 * np.sin(2 * np.pi * 0.5 * t), 0.3 * np.cos(2 * np.pi * 0.3 * t)], axis=1)
    noise = rng.normal(size=clean.shape) * 0.05
    opt = OneEuroOptions(rotvec_slices=())
    out = smooth_sequence(clean + noise, FPS, opt)
    skip = 55  # after the start-up half second
    rms_in = np.sqrt(np.mean(noise[skip:] ** 2))
    rms_out = np.sqrt(np.mean((out[skip:] - clean[skip:]) ** 2))
    assert rms_out < 0.7 * rms_in
    # the noise that passes (output on noisy minus output on clean input) is about halved
    passed = out - smooth_sequence(clean, FPS, opt)
    assert np.sqrt(np.mean(passed[skip:] ** 2)) < 0.6 * rms_in
    # jitter (frame-to-frame differences) drops more
    assert np.std(np.diff(out[skip:], axis=0)) < 0.4 * np.std(np.diff((clean + noise)[skip:], axis=0))
    # a larger beta follows a fast move with less lag
    step = np.r_[np.zeros(20), np.linspace(0, 1.0, 20), np.ones(40)][:, None]
    slow = smooth_sequence(step, FPS, OneEuroOptions(beta=0.0, rotvec_slices=()))
    fast = smooth_sequence(step, FPS, OneEuroOptions(beta=5.0, rotvec_slices=()))
    assert np.abs(fast[45] - 1).item() < np.abs(slow[45] - 1).item()


def test_state_round_trip_identical_output():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(60, 9)) * 0.1
    x[:, :3] += np.array([2.8, 0.5, -0.7])
    x[17] = np.nan
    opt = OneEuroOptions.for_hand_pose(9)
    ref = smooth_sequence(x, FPS, opt)
    f = OneEuroFilter(opt, FPS)
    out = [f.step(x[i]) for i in range(25)]
    saved = json.loads(json.dumps(f.state()))  # through JSON, as a resumed run reads it
    g = OneEuroFilter.from_state(saved)
    out += [g.step(x[i]) for i in range(25, 60)]
    assert np.array_equal(np.array(out), ref)
    with pytest.raises(ValueError, match="state_version"):
        OneEuroFilter.from_state({"x": None})


def test_rotvec_continuity_across_pi():
    # a rotation about z sweeping through π: a fit reports the rotvec with |r| <= π, which flips sign
    ang = np.linspace(np.pi - 0.3, np.pi + 0.3, 40)
    wrapped = np.where(ang[:, None] <= np.pi, [0, 0, 1] * ang[:, None], [0, 0, -1] * (2 * np.pi - ang[:, None]))
    x = np.concatenate([wrapped, np.zeros((40, 3))], axis=1)
    assert np.max(np.abs(np.diff(x[:, 2]))) > 6  # the raw input jumps by ~2π
    out = smooth_sequence(x, FPS, OneEuroOptions.for_hand_pose(6))
    assert np.max(np.abs(np.diff(out[:, 2]))) < 0.05
    # same rotations as the (continuous) truth, up to filter lag
    for i in (0, 20, 39):
        err = np.linalg.norm(rotvec_to_matrix(out[i, :3]) - rotvec_to_matrix(np.array([0, 0, ang[i]])))
        assert err < 0.1
    # without continuity the filter would average through the identity
    raw = smooth_sequence(x, FPS, OneEuroOptions(rotvec_slices=()))
    assert np.max(np.abs(np.diff(raw[:, 2]))) > 0.3


def test_nearest_rotvec():
    r = np.array([0.0, 0.0, 3.0])
    assert np.allclose(nearest_rotvec(r, [0, 0, -3.2]), [0, 0, 3 - 2 * np.pi])
    assert np.allclose(nearest_rotvec(r, [0, 0, 2.9]), r)
    assert np.allclose(nearest_rotvec(r, [0, 0, 9.5]), [0, 0, 3 + 2 * np.pi])
    assert np.allclose(nearest_rotvec(np.zeros(3), [0, 6.0, 0]), [0, 2 * np.pi, 0])
    for rv in (nearest_rotvec(r, [0, 0, -3.2]), nearest_rotvec(r, [0, 0, 9.5])):
        assert np.allclose(rotvec_to_matrix(rv), rotvec_to_matrix(r), atol=1e-12)


def test_nan_frames_skipped_and_held():
    x = np.linspace(0, 1, 30)[:, None] * np.ones((1, 7))
    x[10:13] = np.nan
    x[5, 4] = np.nan  # one missing element
    out = smooth_sequence(x, FPS, OneEuroOptions.for_hand_pose(7))
    assert np.all(np.isfinite(out))
    assert np.array_equal(out[10], out[9]) and np.array_equal(out[12], out[9])
    assert out[5, 4] == out[4, 4] and out[5, 3] != out[4, 3]
    # all-NaN start: NaN until the first valid sample
    y = np.full((5, 7), np.nan)
    y[3:] = 0.2
    o2 = smooth_sequence(y, FPS, OneEuroOptions.for_hand_pose(7))
    assert np.all(np.isnan(o2[:3])) and np.allclose(o2[3:], 0.2)
    # timestamps that do not increase are refused; bad options too
    f = OneEuroFilter(OneEuroOptions(), FPS)
    f.step(np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="increase"):
        f.step(np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="expected shape"):
        f.step(np.zeros(4), 2.0)
    with pytest.raises(ValueError, match="min_cutoff_hz"):
        OneEuroOptions(min_cutoff_hz=0.0)
    with pytest.raises(ValueError, match="beta"):
        smooth_sequence(np.zeros((3, 4)), FPS, OneEuroOptions(beta=(1.0, 2.0)))
