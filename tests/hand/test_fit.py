"""Hand fit (Eq. 2–3), palm-alignment initialisation, joint limits and shape personalisation."""

import numpy as np
import pytest

from hmdo_geom.hand.fit import PALM_KEYPOINTS, FitOptions, fit_hand, kabsch, palm_alignment
from hmdo_geom.hand.personalise import PersonaliseOptions, load_shape, personalise_shape, save_shape
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.transforms import rotvec_to_matrix

WORKSPACE = np.array([0.0, 0.0, 0.12])


@pytest.fixture(scope="module")
def cameras():
    return list(make_rig(SynthRigOptions(n_cameras=6), seed=0))


def _pose(model, seed, spread=0.7):
    rng = np.random.default_rng(seed)
    th = model.sample_pose(rng, spread=spread)
    th[3:6] = WORKSPACE - model.joints[0] + rng.normal(0, 0.02, 3)
    return th


def _project(cameras, X):
    return np.stack([c.project(X)[0] for c in cameras])


def test_fit_recovers_pose_from_exact_projections(right_hand, cameras):
    th = _pose(right_hand, 1)
    X = right_hand.keypoints(th)
    uv = _project(cameras, X)
    conf = np.full((len(cameras), 21), 0.9)
    fit = fit_hand(right_hand, cameras, uv, conf, X)  # first frame: palm alignment, then the fit
    assert fit.init == "palm" and fit.converged, fit.reason
    assert np.max(np.linalg.norm(fit.keypoints - X, axis=1)) < 1e-3
    assert np.nanmax(fit.reprojection_error_px) < 0.5
    # from 2D only (no triangulated keypoints) with a warm start near the truth
    th0 = th.copy()
    th0[6:] = right_hand.clamp(th + 0.1)[6:]
    fit2 = fit_hand(right_hand, cameras, uv, conf, None, theta0=th0)
    assert fit2.init == "previous"
    assert np.max(np.linalg.norm(fit2.keypoints - X, axis=1)) < 1e-3


def test_fit_noisy_projections_with_outliers(right_hand, cameras):
    """σ = 6 px at 2048×1536 (f ≈ 2319 px, 0.75 m: 1.9 mm per view and axis) and 10 % outliers, 6 views."""
    rng = np.random.default_rng(5)
    th = _pose(right_hand, 2)
    X = right_hand.keypoints(th)
    uv = _project(cameras, X) + rng.normal(0, 6.0, (len(cameras), 21, 2))
    out = rng.random((len(cameras), 21)) < 0.1
    uv[out] += rng.uniform(-150, 150, (int(out.sum()), 2))
    conf = np.clip(rng.normal(0.85, 0.05, (len(cameras), 21)), 0, 1)
    # a stand-in for the triangulated keypoints: the truth with 3 mm noise
    kp3d = X + rng.normal(0, 0.003, X.shape)
    kp3d[7] = np.nan
    fit = fit_hand(right_hand, cameras, uv, conf, kp3d, options=FitOptions(sigma_px=6.0))
    err = np.linalg.norm(fit.keypoints - X, axis=1)
    # 6 views of σ ≈ 1.9 mm each give ~0.8 mm per axis; the model's constraints keep it there
    assert np.mean(err) < 3e-3 and np.max(err) < 8e-3, err
    lo, hi = right_hand.limits()
    assert np.all(fit.theta >= lo) and np.all(fit.theta <= hi)


def test_palm_alignment_recovers_global_pose(right_hand, cameras):
    th = _pose(right_hand, 3, spread=0.9)  # curled fingers do not move the palm keypoints
    th[:3] = np.array([2.0, -1.0, 0.5])
    X = right_hand.keypoints(th)
    X[[2, 3, 4, 8]] = np.nan  # finger keypoints do not matter
    init = palm_alignment(right_hand, X)
    assert init is not None
    np.testing.assert_allclose(rotvec_to_matrix(init[:3]), rotvec_to_matrix(th[:3]), atol=1e-9)
    np.testing.assert_allclose(init[3:6], th[3:6], atol=1e-9)
    assert np.all(init[6:] == 0)
    palm = list(PALM_KEYPOINTS)
    np.testing.assert_allclose(right_hand.keypoints(init)[palm], X[palm], atol=1e-9)
    # too few palm keypoints: no initialisation, and the fit says why
    Y = X.copy()
    Y[palm[2:]] = np.nan
    assert palm_alignment(right_hand, Y) is None
    Z = right_hand.keypoints(th)
    fit = fit_hand(right_hand, cameras, _project(cameras, Z), np.full((len(cameras), 21), 0.9), Y)
    assert not fit.converged and fit.reason.startswith("palm alignment") and fit.init == "palm"


def test_kabsch_exact():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(6, 3))
    R = rotvec_to_matrix(np.array([0.3, -1.2, 2.0]))
    R2, t2 = kabsch(P, P @ R.T + [1.0, 2.0, 3.0])
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, [1.0, 2.0, 3.0], atol=1e-12)


def test_fit_respects_joint_limits(right_hand, cameras):
    lo, hi = right_hand.limits()
    th = _pose(right_hand, 4, spread=0.3)
    th[6:] = 0.0
    # hyper-extended fingers (beyond the lower limits) and over-curled index: unreachable for the model
    over = th.copy()
    over[6:] = np.where(np.arange(22) % 2 == 0, lo[6:] - 0.4, hi[6:] + 0.4)
    X = right_hand.keypoints(over)  # forward kinematics does not clamp
    uv = _project(cameras, X)
    conf = np.full((len(cameras), 21), 0.9)
    fit = fit_hand(right_hand, cameras, uv, conf, X, theta0=th)
    assert np.all(fit.theta >= lo - 1e-12) and np.all(fit.theta <= hi + 1e-12)
    assert np.sum(np.isclose(fit.theta[6:], lo[6:]) | np.isclose(fit.theta[6:], hi[6:])) >= 5


def test_fit_fails_with_a_reason(right_hand, cameras):
    uv = np.full((len(cameras), 21, 2), np.nan)
    conf = np.zeros((len(cameras), 21))
    fit = fit_hand(right_hand, cameras, uv, conf, None)
    assert not fit.converged and "too few observations" in fit.reason and fit.n_iterations == 0
    assert np.all(np.isfinite(fit.theta))
    with pytest.raises(ValueError, match="points_2d"):
        fit_hand(right_hand, cameras, np.zeros((2, 21, 2)), np.zeros((2, 21)), None)


def test_personalise_recovers_perturbed_shape(right_hand, cameras, tmp_path):
    rng = np.random.default_rng(7)
    true = np.clip(1.0 + rng.normal(0, 0.06, 16), 0.88, 1.12)
    frames = []
    for f in range(4):
        th = _pose(right_hand, 10 + f, spread=0.7)
        X = right_hand.keypoints(th, shape=true)
        uv = _project(cameras, X) + rng.normal(0, 0.5, (len(cameras), 21, 2))
        frames.append((cameras, uv, np.full((len(cameras), 21), 0.9), X + rng.normal(0, 0.0005, X.shape)))
    res = personalise_shape(right_hand, frames, PersonaliseOptions(max_frames=4, iterations=12))
    assert res.frames_used == [0, 1, 2, 3]
    # at the noise floor (0.5 px per axis: mean norm 0.63 px), well below the initial shape's error
    assert res.reprojection_px < 0.7 < res.reprojection_px_initial
    assert np.max(np.abs(res.shape - true)) < 0.01, np.abs(res.shape - true)
    path = save_shape(tmp_path / "subject.json", res, side="right", provenance={"tool": "test"})
    shape, side = load_shape(path)
    assert side == "right"
    np.testing.assert_allclose(shape, res.shape)
    with pytest.raises(FileNotFoundError):
        load_shape(tmp_path / "absent.json")


def test_fast_keypoint_jacobian_matches_model(right_hand):
    from hmdo_geom.hand.fit import keypoint_jacobian

    rng = np.random.default_rng(11)
    for _ in range(3):
        th = right_hand.sample_pose(rng)
        shape = 1.0 + rng.normal(0, 0.05, 16)
        X, J = right_hand.keypoint_jacobian(th, shape=shape)
        X2, J2 = keypoint_jacobian(right_hand, th, shape=shape)
        np.testing.assert_allclose(X2, X, atol=1e-15)
        np.testing.assert_allclose(J2, J, atol=1e-12)
    # and against central differences of the keypoints
    eps = 1e-6
    num = np.stack([(right_hand.keypoints(th + eps * e) - right_hand.keypoints(th - eps * e)) / (2 * eps)
                    for e in np.eye(len(th))], axis=-1)
    np.testing.assert_allclose(keypoint_jacobian(right_hand, th)[1], num, atol=1e-6)


def test_undistorted_observations_match_camera(cameras):
    from hmdo_geom.hand.fit import undistorted_observations

    rng = np.random.default_rng(2)
    uv = rng.uniform(0, 2000, (len(cameras), 21, 2))
    uv[1, 4] = np.nan
    got = undistorted_observations(cameras, uv)
    ref = np.stack([c.undistort_image_points(np.nan_to_num(u)) for c, u in zip(cameras, uv, strict=True)])
    ok = np.isfinite(uv).all(axis=2)
    np.testing.assert_allclose(got[ok], ref[ok], atol=1e-8)
    assert np.all(np.isnan(got[1, 4]))
