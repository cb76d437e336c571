"""Hand model: surface topology, bone-heat weights, FK, LBS, limits, mirror and Jacobians."""

import numpy as np
import pytest

from hmdo_geom.hand.model import HandModel, PoseMode, anatomical_to_free, mirror_pose
from hmdo_geom.hand.skeleton import JOINT_KEYPOINT, MIRROR, TIP_KEYPOINTS, anatomical_dofs, make_skeleton
from hmdo_geom.mesh.topology import topology_report
from hmdo_geom.mesh.trimesh import TriMesh

TIPS = list(TIP_KEYPOINTS)


def test_rest_surface_is_closed_genus0_near_paper_size(right_hand):
    rep = topology_report(TriMesh(vertices=right_hand.vertices, faces=right_hand.faces))
    assert rep.is_watertight and rep.genus == 0 and rep.n_components == 1 and rep.is_oriented
    assert rep.volume > 0
    assert abs(rep.n_vertices - 6829) / 6829 < 0.1
    ext = np.subtract(rep.bbox_max, rep.bbox_min)
    assert 0.19 < ext[0] < 0.23  # wrist stub to middle fingertip, adult hand
    # every keypoint but the tips lies inside the hand, the tips on its surface
    from hmdo_geom.mesh.inside import contains

    kp = right_hand.rest_keypoints
    inner = [k for k in range(21) if k not in TIPS]
    assert contains(right_hand.rest_mesh, kp[inner]).all()


def test_weights_nonnegative_sum_to_one_and_local(right_hand):
    W = right_hand.weights
    assert W.min() >= 0.0
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
    # tip vertices belong to the distal bone; weights are smooth: no vertex jumps bones across an edge
    assert (W[right_hand.tip_vertices, [3, 6, 9, 12, 15]] > 0.95).all()
    e = np.concatenate([right_hand.faces[:, [0, 1]], right_hand.faces[:, [1, 2]], right_hand.faces[:, [2, 0]]])
    assert np.abs(W[e[:, 0]] - W[e[:, 1]]).max() < 0.5


def test_rest_pose_reproduces_rest_mesh(right_hand):
    for mode in PoseMode:
        np.testing.assert_array_equal(right_hand.keypoints(HandModel.zero_pose(mode), mode),
                                      right_hand.rest_keypoints)
        np.testing.assert_allclose(right_hand.skin(HandModel.zero_pose(mode), mode), right_hand.vertices,
                                   atol=1e-15)


def test_fk_tips_lie_on_skinned_mesh(right_hand):
    rng = np.random.default_rng(3)
    for _ in range(5):
        th = HandModel.sample_pose(rng)
        V = right_hand.skin(th)
        kp = right_hand.keypoints(th)
        d = np.linalg.norm(V[right_hand.tip_vertices] - kp[TIPS], axis=1)
        assert d.max() < 0.5e-3


def test_joint_limits_hold_and_are_measurable(right_hand):
    rng = np.random.default_rng(1)
    lo, hi = HandModel.limits()
    th = rng.uniform(-4, 4, HandModel.n_params())
    c = HandModel.clamp(th)
    assert np.all(c[6:] >= lo[6:]) and np.all(c[6:] <= hi[6:])
    np.testing.assert_array_equal(HandModel.clamp(c), c)
    np.testing.assert_array_equal(c[:6], th[:6])
    # the PIP flexion angle is the angle the middle bone turns through (its flexion axis is normal to it)
    joint, axis, _, _ = anatomical_dofs()
    d = int(np.flatnonzero((joint == 5) & (axis == 0))[0])  # index PIP
    for angle in (0.3, 1.2, np.deg2rad(110)):
        t = HandModel.zero_pose()
        t[6 + d] = angle
        kp0, kp1 = right_hand.rest_keypoints, right_hand.keypoints(HandModel.clamp(t))
        v0, v1 = kp0[7] - kp0[6], kp1[7] - kp1[6]
        np.testing.assert_allclose(kp1[:7], kp0[:7], atol=1e-15)
        a = np.arccos(np.clip(v0 @ v1 / np.linalg.norm(v0) / np.linalg.norm(v1), -1, 1))
        assert a == pytest.approx(angle, abs=1e-7)
        # positive flexion curls towards the palm (-z)
        assert kp1[8, 2] < kp0[8, 2]
    for bad in (np.zeros(5), np.zeros(51)):
        with pytest.raises(ValueError, match="theta"):
            right_hand.keypoints(bad)


def test_left_right_mirror(right_hand):
    left = right_hand.mirrored()
    assert left.side == "left"
    rng = np.random.default_rng(5)
    for mode in PoseMode:
        th = HandModel.sample_pose(rng)
        if mode is PoseMode.FREE:
            th = anatomical_to_free(right_hand, th)
        np.testing.assert_allclose(left.skin(mirror_pose(th, mode), mode), right_hand.skin(th, mode) @ MIRROR,
                                   atol=1e-12)
    # the generated left model is the mirror of the right, thumb on -y
    sk = make_skeleton("left")
    np.testing.assert_allclose(sk.joints, make_skeleton("right").joints @ MIRROR)
    assert sk.keypoints[4, 1] < 0 < make_skeleton("right").keypoints[4, 1]
    rep = topology_report(left.rest_mesh)
    assert rep.is_watertight and rep.genus == 0 and rep.volume > 0


def test_free_and_anatomical_agree(right_hand):
    th = HandModel.sample_pose(np.random.default_rng(9))
    np.testing.assert_allclose(right_hand.keypoints(anatomical_to_free(right_hand, th), "free"),
                               right_hand.keypoints(th), atol=1e-12)


@pytest.mark.parametrize("mode", list(PoseMode))
def test_keypoint_jacobian_matches_finite_differences(right_hand, mode):
    rng = np.random.default_rng(11)
    th = HandModel.sample_pose(rng)
    if mode is PoseMode.FREE:
        th = anatomical_to_free(right_hand, th) + rng.normal(0, 0.1, HandModel.n_params(mode)) * (
            np.arange(HandModel.n_params(mode)) >= 6)
    shape = np.concatenate([[1.05], rng.uniform(0.9, 1.1, 15)])
    X, J = right_hand.keypoint_jacobian(th, mode, shape)
    np.testing.assert_allclose(X, right_hand.keypoints(th, mode, shape))
    eps = 1e-6
    Jn = np.empty_like(J)
    for i in range(len(th)):
        d = np.zeros_like(th)
        d[i] = eps
        fwd, bwd = right_hand.keypoints(th + d, mode, shape), right_hand.keypoints(th - d, mode, shape)
        Jn[:, :, i] = (fwd - bwd) / (2 * eps)
    np.testing.assert_allclose(J, Jn, atol=1e-8)


def test_shape_scales_bones(right_hand):
    shape = np.ones(16)
    shape[0] = 1.1
    j = 5  # index PIP joint: its bone runs PIP -> DIP
    shape[j] = 1.25
    kp0 = right_hand.rest_keypoints
    kp = right_hand.keypoints(HandModel.zero_pose(), shape=shape)
    k = JOINT_KEYPOINT[j]
    assert np.linalg.norm(kp[k + 1] - kp[k]) == pytest.approx(1.1 * 1.25 * np.linalg.norm(kp0[k + 1] - kp0[k]))
    assert np.linalg.norm(kp[k] - kp[k - 1]) == pytest.approx(1.1 * np.linalg.norm(kp0[k] - kp0[k - 1]))
    # the skinned rest surface follows: the tip vertex stays at the tip keypoint
    V = right_hand.skin(HandModel.zero_pose(), shape=shape)
    assert np.linalg.norm(V[right_hand.tip_vertices[1]] - kp[8]) < 0.5e-3


def test_save_load_round_trip(right_hand, tmp_path):
    right_hand.save(tmp_path / "m.npz")
    m = HandModel.load(tmp_path / "m.npz")
    th = HandModel.sample_pose(np.random.default_rng(2))
    np.testing.assert_array_equal(m.skin(th), right_hand.skin(th))
    assert m.side == "right"
    with pytest.raises(FileNotFoundError):
        HandModel.load(tmp_path / "none.npz")
