"""Ray-cast silhouettes: analytic areas, exact hand occlusion, batched populations = single poses."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.camera import Camera
from hmdo_geom.mesh.primitives import box, icosphere
from hmdo_geom.mesh.rays import RayCaster
from hmdo_geom.objpose.silhouette import SilhouetteRenderer, mask_roi
from hmdo_geom.transforms import look_at, rotvec_to_matrix

F = 400.0
W, H = 200, 160


def _camera(eye=(0.0, 0.0, -1.0), target=(0.0, 0.0, 0.0), name="c0") -> Camera:
    R, t = look_at(np.array(eye, float), np.array(target, float), up=(0.0, -1.0, 0.0))
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    return Camera(name=name, size_wh=(W, H), K=K, R=R, t=t)


def _full(renderer, cams, R, t, hand=None):
    frame = renderer.prepare(cams, None, hand_mesh=hand)
    return renderer.render(frame, R, t)


def test_sphere_silhouette_area_is_the_analytic_disc():
    r, d = 0.1, 1.0
    cam = _camera(eye=(0.0, 0.0, -d))
    sil = _full(SilhouetteRenderer(icosphere(r, 5)), [cam], np.eye(3), np.zeros(3))[0]
    rho = F * r / np.sqrt(d ** 2 - r ** 2)  # tangent cone half-angle: tan = r / sqrt(d² − r²)
    expected = np.pi * rho ** 2
    assert abs(sil.sum() - expected) < 0.01 * expected
    ys, xs = np.nonzero(sil)
    assert abs(xs.mean() - (W - 1) / 2) < 0.5 and abs(ys.mean() - (H - 1) / 2) < 0.5


def test_box_silhouette_is_the_front_face_rectangle():
    ex, ey, ez = 0.2, 0.1, 0.3
    d = 1.0
    cam = _camera(eye=(0.0, 0.0, -d))
    sil = _full(SilhouetteRenderer(box((ex, ey, ez))), [cam], np.eye(3), np.zeros(3))[0]
    z_front = d - ez / 2
    w_px, h_px = F * ex / z_front, F * ey / z_front
    expected = w_px * h_px
    assert abs(sil.sum() - expected) <= 2 * (w_px + h_px)  # one pixel row/column of rounding per edge
    rows = np.nonzero(sil.any(axis=1))[0]
    cols = np.nonzero(sil.any(axis=0))[0]
    assert abs(len(cols) - w_px) <= 1.5 and abs(len(rows) - h_px) <= 1.5


def test_hand_in_front_removes_exactly_its_pixels_and_a_hand_behind_removes_none():
    obj = box((0.3, 0.3, 0.1))
    cam = _camera(eye=(0.0, 0.0, -1.0))
    rend = SilhouetteRenderer(obj)
    R, t = rotvec_to_matrix(np.array([0.1, -0.2, 0.05])), np.array([0.01, 0.0, 0.02])
    bare = _full(rend, [cam], R, t)[0]
    front = icosphere(0.05, 3, center=(0.03, -0.02, -0.3))
    behind = icosphere(0.05, 3, center=(0.03, -0.02, 0.4))
    o, dirs = cam.pixel_rays(normalize=False)
    hand_px = RayCaster(front).cast(o, dirs).hit.reshape(H, W)
    assert (hand_px & bare).sum() > 500  # the hand really covers part of the object
    occluded = _full(rend, [cam], R, t, hand=front)[0]
    np.testing.assert_array_equal(occluded, bare & ~hand_px)
    np.testing.assert_array_equal(_full(rend, [cam], R, t, hand=behind)[0], bare)


def test_population_batch_matches_single_poses_and_the_foundation_caster():
    obj = box((0.2, 0.12, 0.08))
    cams = [_camera(eye=(0.0, 0.0, -1.0), name="a"), _camera(eye=(0.8, 0.2, -0.6), name="b")]
    rend = SilhouetteRenderer(obj, max_rays_per_call=20_000)  # forces several Embree calls
    rng = np.random.default_rng(0)
    rv = rng.normal(0, 0.4, (7, 3))
    Rs = np.stack([rotvec_to_matrix(v) for v in rv])
    ts = rng.normal(0, 0.03, (7, 3))
    truth = _full(rend, cams, Rs[0], ts[0])
    masks = np.stack(truth)
    rois = [mask_roi(m, margin=0.5) for m in masks]
    frame = rend.prepare(cams, masks, rois=rois)
    batch = rend.iou(frame, Rs, ts)
    for p in range(7):
        single = rend.iou(frame, Rs[p][None], ts[p][None])[0]
        np.testing.assert_allclose(batch[p], single)
    np.testing.assert_allclose(batch[0], 1.0)
    assert (batch[1:] < 0.99).all()
    caster = RayCaster(obj)
    for ci, cam in enumerate(cams):
        o, dirs = cam.pixel_rays(normalize=False)
        ref = caster.cast(o, dirs, world_from_body={0: (Rs[0], ts[0])}).hit.reshape(H, W)
        np.testing.assert_array_equal(truth[ci], ref)


def test_coarse_level_uses_area_averaged_masks():
    obj = icosphere(0.1, 4)
    cam = _camera()
    rend = SilhouetteRenderer(obj)
    masks = np.stack(_full(rend, [cam], np.eye(3), np.zeros(3)))
    frame = rend.prepare([cam], masks, scale=0.25)
    assert frame.sizes_wh[0] == (W // 4, H // 4)
    assert abs(frame.target_area[0] - masks.sum() / 16) < 1e-3 * masks.sum()
    iou = rend.iou(frame, np.eye(3)[None], np.zeros((1, 3)))[0, 0]
    assert 0.9 < iou <= 1.0
    with pytest.raises(ValueError, match="masks"):
        rend.prepare([cam], masks[:, :10], scale=0.5)


def test_measured_ious_on_the_projected_box_equal_the_whole_image_ious():
    from hmdo_geom.objpose.estimate import pose_ious

    obj = box((0.2, 0.12, 0.08))
    cams = [_camera(eye=(0.0, 0.0, -1.0), name="a"), _camera(eye=(0.8, 0.2, -0.6), name="b")]
    rend = SilhouetteRenderer(obj)
    R, t = rotvec_to_matrix(np.array([0.3, -0.1, 0.4])), np.array([0.01, -0.02, 0.0])
    masks = np.stack(_full(rend, cams, rotvec_to_matrix(np.array([0.25, -0.1, 0.45])), np.array([0.0, -0.02, 0.01])))
    whole = rend.iou(rend.prepare(cams, masks), R[None], t[None])[0]  # every pixel of both images cast
    np.testing.assert_allclose(pose_ious(rend, cams, masks, R, t), whole, rtol=1e-6)
    assert (whole > 0.5).all() and (whole < 0.99).all()


def test_hand_depths_cast_only_in_the_hand_box_equal_a_cast_of_every_pixel():
    # a distorted camera, a hand partly outside the object's ROI: the per-pixel depths folded into the ray
    # directions must equal those of casting the hand on every ROI pixel
    cam = _camera(eye=(0.05, 0.02, -1.0))
    cam = Camera(name="c0", size_wh=(W, H), K=cam.K, dist=np.array([-0.12, 0.03, 0.001, -0.002, 0.0]), R=cam.R,
                 t=cam.t)
    hand = icosphere(0.06, 3, center=(0.08, -0.03, -0.3))
    rend = SilhouetteRenderer(box((0.3, 0.3, 0.1)))
    roi = (20, 15, 170, 140)
    frame = rend.prepare([cam], None, rois=[roi], hand_mesh=hand)
    o, d = cam.pixel_rays(normalize=False)
    d = d.reshape(H, W, 3)[roi[1]:roi[3], roi[0]:roi[2]].reshape(-1, 3)
    hit = RayCaster(hand).cast(np.broadcast_to(o[0], d.shape), d)
    depth = np.where(hit.hit, hit.t_hit, 1000.0)
    assert 200 < hit.hit.sum() < len(d) // 2  # the hand covers part of the ROI, not all of it
    np.testing.assert_allclose(frame.directions, d * depth[:, None], rtol=1e-5, atol=1e-6)


def test_render_pose_on_the_projected_box_equals_the_whole_image_render():
    # a distorted camera, a hand in front of part of the object, a camera the object projects outside of
    cam = _camera(eye=(0.05, 0.02, -1.0), name="a")
    cam = Camera(name="a", size_wh=(W, H), K=cam.K, dist=np.array([-0.12, 0.03, 0.001, -0.002, 0.0]), R=cam.R, t=cam.t)
    away = _camera(eye=(0.0, 0.0, -1.0), target=(0.0, 5.0, 0.0), name="away")
    cams = [cam, _camera(eye=(0.8, 0.2, -0.6), name="b"), away]
    rend = SilhouetteRenderer(box((0.2, 0.12, 0.08)))
    hand = icosphere(0.04, 3, center=(0.03, -0.01, -0.2))
    R, t = rotvec_to_matrix(np.array([0.3, -0.1, 0.4])), np.array([0.01, -0.02, 0.0])
    n0 = rend.n_evaluations
    sils = rend.render_pose(cams, R, t, hand_mesh=hand)
    assert rend.n_evaluations == n0
    whole = _full(rend, cams, R, t, hand)
    for s, w in zip(sils, whole, strict=True):
        np.testing.assert_array_equal(s, w)
    assert sils[0].sum() > 500 and not sils[2].any()
    assert (_full(rend, cams[:1], R, t)[0] & ~sils[0]).sum() > 50  # the hand hides part of the object


def test_boundary_restricted_frame_gives_the_full_ious_for_poses_near_its_own_and_casts_fewer_rays():
    from hmdo_geom.objpose.silhouette import restrict_to_boundary

    obj = box((0.2, 0.12, 0.08))
    cams = [_camera(eye=(0.0, 0.0, -1.0), name="a"), _camera(eye=(0.8, 0.2, -0.6), name="b")]
    rend = SilhouetteRenderer(obj)
    R0, t0 = rotvec_to_matrix(np.array([0.3, -0.1, 0.4])), np.array([0.01, -0.02, 0.0])
    masks = np.stack(_full(rend, cams, rotvec_to_matrix(np.array([0.28, -0.1, 0.42])), np.array([0.0, -0.02, 0.004])))
    hand = icosphere(0.04, 3, center=(0.05, 0.0, -0.3))
    full = rend.prepare(cams, masks, rois=[mask_roi(m, margin=0.3) for m in masks], hand_mesh=hand)
    local = restrict_to_boundary(full, rend.visible(full, R0[None], t0[None])[0], radius_px=4)
    assert local.n_rays < 0.5 * full.n_rays
    # poses moving the silhouette by about a pixel (400 px focal length at 1 m: 1 mm ≈ 0.4 px) and one that moves
    # it by far more than the band: the first agree exactly, the last does not
    rng = np.random.default_rng(1)
    near = [(rotvec_to_matrix(np.array([0.3, -0.1, 0.4]) + rng.normal(0, 0.002, 3)), t0 + rng.normal(0, 0.001, 3))
            for _ in range(6)]
    Rs, ts = np.stack([R0] + [r for r, _ in near]), np.stack([t0] + [t for _, t in near])
    np.testing.assert_allclose(rend.iou(local, Rs, ts), rend.iou(full, Rs, ts), atol=1e-9)
    far_t = (t0 + np.array([0.03, 0.0, 0.0]))[None]
    assert abs(rend.iou(local, R0[None], far_t) - rend.iou(full, R0[None], far_t)).max() > 0.01
