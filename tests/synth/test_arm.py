"""The synthetic forearm (attachment, placement clear of the doll and the table) and the hand's skin colours."""

import numpy as np
import open3d as o3d
import pytest

from hmdo_geom.hand.model import HandModel
from hmdo_geom.hand.skeleton import TIP_KEYPOINTS
from hmdo_geom.synth.arm import (
    ForearmOptions,
    ForearmPose,
    forearm_checks,
    forearm_mesh,
    hand_frame,
    plan_forearm,
)
from hmdo_geom.synth.render import NAIL_RGB, hand_skin_colors
from hmdo_geom.transforms import matrix_to_rotvec, rotvec_to_matrix

CENTER = np.array([0.0, 0.0, 0.15])  # the synthetic rig's workspace centre


@pytest.fixture(scope="module")
def hand() -> HandModel:
    return HandModel.build("right")


def _signed_distance(points: np.ndarray, mesh) -> np.ndarray:
    """(N,) signed distance of points to a closed mesh (negative inside), independent of the code under test."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene.compute_signed_distance(o3d.core.Tensor(points.astype(np.float32)), nsamples=5).numpy()


def _posed(hand: HandModel, R: np.ndarray, wrist: np.ndarray) -> np.ndarray:
    """Keypoints (21, 3) of the rest-shaped hand rotated by R about its wrist, the wrist moved to ``wrist``."""
    th = HandModel.zero_pose()
    th[:3] = matrix_to_rotvec(R)
    th[3:6] = wrist - hand.joints[0]
    return hand.keypoints(th)


def test_forearm_is_closed_attached_at_the_wrist_and_elliptical(hand):
    kp = _posed(hand, rotvec_to_matrix(np.array([0.3, -0.2, 1.0])), np.array([0.05, 0.02, 0.2]))
    o = ForearmOptions()
    arm = forearm_mesh(kp, ForearmPose(flexion=0.4, deviation=-0.2, length=0.25), options=o)
    assert arm.vertex_colors is not None and arm.vertex_normals is not None
    # closed and outward: the wrist keypoint lies inside it, by more than a centimetre (the cap towards the hand is
    # half the attachment's half width deep), less than the attachment's half width
    sd = _signed_distance(kp[[0]], arm)[0]
    assert -0.5 * o.attach_width - 1e-3 < sd < -0.01
    # 25 cm along the axis: the far pole is about length + a cap away from the wrist
    far = np.linalg.norm(arm.vertices - kp[0], axis=1).max()
    assert 0.25 < far < 0.25 + 0.5 * o.far_width + 0.01
    # straight, 20 cm from the wrist: about 6.8 cm wide (hand's y) and 5.5 cm thick (hand's z)
    straight = forearm_mesh(kp, ForearmPose(length=0.25), options=o, colored=False)
    R, t = hand_frame(kp)
    local = (straight.vertices - t) @ R
    ring = local[np.abs(local[:, 0] + 0.2) < 0.004]
    width, thickness = np.ptp(ring[:, 1]), np.ptp(ring[:, 2])
    assert width == pytest.approx(0.068, abs=0.004) and thickness == pytest.approx(0.055, abs=0.004)


def test_hand_frame_axes(hand):
    R, t = hand_frame(hand.rest_keypoints)
    # the rest hand: fingers along +x, thumb towards +y, back of the hand +z (the hand model's own frame)
    np.testing.assert_allclose(R, np.eye(3), atol=0.15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(t, hand.rest_keypoints[0])
    with pytest.raises(ValueError, match="keypoints"):
        hand_frame(np.zeros((20, 3)))


def test_planned_forearm_bends_around_the_doll_and_leaves_the_workspace(hand, uv_sphere):
    # a horizontal hand, fingers towards the workspace centre: straight, its arm would run through a "doll" (a 6 cm
    # ball) 14 cm behind the wrist
    wrist = np.array([0.12, 0.0, 0.18])
    R = rotvec_to_matrix(np.array([0.0, 0.0, np.pi]))  # fingers along -x
    frames = [_posed(hand, rotvec_to_matrix(np.array([0.0, 0.0, 0.05 * k])) @ R, wrist + [0.0, 0.004 * k, 0.0])
              for k in range(4)]
    ball = uv_sphere(0.06, wrist + [0.14, 0.0, 0.0])
    straight = forearm_mesh(frames[0], ForearmPose(length=0.25), colored=False)
    assert (_signed_distance(ball.vertices, straight) < 0).any()  # the test's premise
    pose = plan_forearm(np.stack(frames), [ball.vertices] * 4, workspace_center=CENTER)
    assert pose.clear and pose.length == pytest.approx(0.25)
    for kp in frames:
        arm = forearm_mesh(kp, pose, colored=False)
        # no part of one inside the other, and the arm above the table
        assert _signed_distance(ball.vertices, arm).min() > 0.0
        assert _signed_distance(arm.vertices, ball).min() > 0.0
        assert arm.vertices[:, 2].min() > 0.0
        # it enters from outside the workspace: its far end is farther from the centre than the wrist
        R_h, t_h = hand_frame(kp)
        far = np.linalg.norm(arm.vertices - kp[0], axis=1).argmax()
        assert np.linalg.norm(arm.vertices[far] - CENTER) > np.linalg.norm(kp[0] - CENTER) + 0.1
    chk = forearm_checks(pose, [hand_frame(k) for k in frames], np.zeros((0, 3)), CENTER)
    assert chk["outward"] > 0.1 and chk["table_gap"] > 0.0


def test_planned_forearm_shortens_when_no_bend_clears(hand, uv_sphere):
    # a hand inside a closed 20 cm shell (about its wrist): no bend lets a 25 cm arm out; 15 cm is the longest that
    # keeps the 1 cm clearance (far pole 15 + 1.7 cm from the wrist)
    wrist = np.array([0.0, 0.0, 0.2])
    kp = _posed(hand, rotvec_to_matrix(np.array([0.0, np.pi / 2, 0.0])), wrist)  # fingers down, the arm up
    shell = uv_sphere(0.2, wrist, 40)
    pose = plan_forearm(kp[None], [shell.vertices], workspace_center=CENTER)
    assert pose.clear and pose.length == pytest.approx(0.15)
    arm = forearm_mesh(kp, pose, colored=False)
    assert _signed_distance(shell.vertices, arm).min() > 0.0
    assert np.linalg.norm(arm.vertices - wrist, axis=1).max() < 0.2


def test_forearm_options_validate():
    with pytest.raises(ValueError, match="min_length"):
        ForearmOptions(min_length=0.3)
    with pytest.raises(ValueError, match="n_rings"):
        ForearmOptions(n_rings=2)
    with pytest.raises(ValueError, match="hand_keypoints"):
        plan_forearm(np.zeros((3, 20, 3)), [np.zeros((1, 3))] * 3)


def test_nails_are_on_the_backs_of_the_finger_tips(hand):
    colors = hand_skin_colors(hand)
    assert colors.shape == (len(hand.vertices), 3) and colors.dtype == np.uint8
    kp = hand.rest_keypoints
    # nail-coloured: greener than any skin vertex can be (skin G ≤ 172 × 1.06 × 1.005 × 1.03 ≈ 189)
    nail = colors[:, 1] > 192
    assert np.abs(colors[nail].astype(int) - NAIL_RGB).max() < 40
    d_tip = np.linalg.norm(hand.vertices[:, None] - kp[list(TIP_KEYPOINTS)][None], axis=2)  # (N, 5)
    assert d_tip[nail].min(axis=1).max() < 0.025  # every nail vertex near a tip
    per_tip = np.bincount(d_tip[nail].argmin(axis=1), minlength=5)
    assert np.all(per_tip >= 8), per_tip
    # the four fingers' nails are on the back of the distal segment (the rest hand's back is +z)
    for i, t in enumerate(TIP_KEYPOINTS[1:], start=1):
        mine = nail & (d_tip.argmin(axis=1) == i)
        d = kp[t] - kp[t - 1]
        up = np.cross(d, np.cross([0.0, 0.0, 1.0], d))  # +z made normal to the segment
        assert np.all((hand.vertices[mine] - kp[t - 1]) @ up > 0)
    # the skin itself varies (a texture) and the back is darker than the palm
    skin = ~nail
    n = hand.rest_mesh.compute_vertex_normals()
    lum = colors.astype(float).sum(axis=1)
    back, palm = skin & (n[:, 2] > 0.7), skin & (n[:, 2] < -0.7)
    assert lum[back].mean() < lum[palm].mean() - 15
    assert lum[back].std() > 3.0


def test_the_old_world_has_no_forearm_and_flat_skin(hand):
    from hmdo_geom.synth.sequence import SequenceOptions, hand_look

    kp = _posed(hand, np.eye(3), np.array([0.1, 0.0, 0.2]))[None]
    far_doll = [np.array([[-0.3, 0.0, 0.05]])]
    old = hand_look(hand, kp, far_doll, CENTER, SequenceOptions(forearm=False, skin=False))
    assert old.forearm is None and old.colors is None and old.wrap == 0.0
    bodies = old.bodies(hand, hand.posed_mesh(HandModel.zero_pose()), kp[0])
    assert len(bodies) == 1 and bodies[0].instance_id == 2
    new = hand_look(hand, kp, far_doll, CENTER, SequenceOptions())
    bodies = new.bodies(hand, hand.posed_mesh(HandModel.zero_pose()), kp[0])
    assert len(bodies) == 2 and {b.instance_id for b in bodies} == {2} and new.forearm.clear
