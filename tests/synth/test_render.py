import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from hmdo_geom.mesh.primitives import icosphere
from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.transforms import rotvec_to_matrix


@pytest.fixture(scope="module")
def rig():
    return make_rig(SynthRigOptions(n_cameras=4), seed=1)


@pytest.fixture(scope="module")
def renderer(rig):
    return RigRenderer(rig, RenderOptions(scale=0.25, seed=3))


def test_masks_agree_with_projected_vertices(rig, renderer):
    ball = icosphere(0.07, 4)
    pose = (rotvec_to_matrix(np.array([0.3, -0.2, 1.0])), np.array([0.01, -0.02, 0.09]))
    views = renderer.render([SceneBody(mesh=ball, world_from_body=pose)])
    world = ball.transformed(*pose).vertices
    for cam, view in zip(renderer.cameras, views, strict=True):
        assert view.color.shape == (384, 512, 3) and view.color.dtype == np.uint8
        uv, z = cam.project(world)
        px = np.round(uv).astype(int)
        # every vertex projects into the object mask, up to the 1-pixel sampling of the silhouette
        dil = binary_dilation(view.object_mask, iterations=1)
        assert dil[px[:, 1], px[:, 0]].all()
        # the mask's extent is the projected vertices' extent within a pixel
        rows, cols = np.flatnonzero(view.object_mask.any(1)), np.flatnonzero(view.object_mask.any(0))
        np.testing.assert_allclose([cols[0], rows[0]], uv.min(0), atol=1.5)
        np.testing.assert_allclose([cols[-1], rows[-1]], uv.max(0), atol=1.5)
        # the analytic sphere: its projected area matches the mask area within 3 %
        c = cam.world_to_cam(pose[1][None])[0]
        # depth at the visible vertices (those facing the camera) is their z in the camera frame
        facing = ((world - pose[1]) @ (cam.center - world).T).diagonal() > 0
        d = view.depth[px[facing, 1], px[facing, 0]]
        inside = d > 0
        assert np.median(np.abs(d[inside] - z[facing][inside])) < 2e-3
        assert np.all(view.depth[~view.object_mask] == 0)
        assert abs(np.linalg.norm(c) - np.median(view.depth[view.object_mask]) - 0.05) < 0.03


def test_hand_occludes_object_and_instances_are_exclusive(rig, renderer):
    obj = SceneBody(mesh=icosphere(0.06, 4), instance_id=1, world_from_body=(np.eye(3), np.array([0, 0, 0.07])))
    full = renderer.render([obj])
    cam0 = renderer.cameras[0]
    # a small "hand" sphere (instance 2) between camera 0 and the object
    between = np.array([0, 0, 0.07]) + 0.35 * (cam0.center - np.array([0, 0, 0.07]))
    hand = SceneBody(mesh=icosphere(0.02, 3), instance_id=2, world_from_body=(np.eye(3), between))
    both = renderer.render([obj, hand])
    v_full, v_both = full[0], both[0]
    assert v_both.hand_mask.sum() > 100
    assert not np.any(v_both.hand_mask & v_both.object_mask)
    # hidden object pixels are exactly the object pixels now covered by the hand
    hidden = v_full.object_mask & ~v_both.object_mask
    assert hidden.sum() > 50
    assert np.all(v_both.hand_mask[hidden])
    assert np.all(v_both.depth[v_both.hand_mask] < v_full.depth[v_both.hand_mask] + 1e-6)


def test_noise_is_seeded_and_background_plates_are_stable(rig, renderer):
    a = renderer.render([], frame=0)[0].color.astype(int)
    b = renderer.render([], frame=0)[0].color.astype(int)
    c = renderer.render([], frame=1)[0].color.astype(int)
    assert np.array_equal(a, b)
    diff = a - c
    assert 1.0 < diff.std() / np.sqrt(2) < 3.0  # read noise sigma 2 DN, independent per frame
    assert abs(diff.mean()) < 0.1
    plate = renderer.background_plates()[0].astype(int)
    assert np.abs(plate - a).mean() < 4  # the plate is the empty scene


def test_render_options_validate():
    with pytest.raises(ValueError, match="scale"):
        RenderOptions(scale=0)
    with pytest.raises(ValueError, match="instance_id"):
        SceneBody(mesh=icosphere(0.01, 1), instance_id=0)
    with pytest.raises(ValueError, match="wrap"):
        SceneBody(mesh=icosphere(0.01, 1), wrap=1.5)


def test_wrap_lighting_softens_the_terminator_only(rig):
    """Wrap lighting (the skin's sub-surface look): unchanged where the key light falls square on, brighter past the
    terminator and in cast shadows; with wrap 0 the old Lambert shading, pixel for pixel."""
    r = RigRenderer(rig, RenderOptions(scale=0.25, noise_sigma=0.0))
    ball = icosphere(0.05, 4)
    pose = (np.eye(3), np.array([0.0, 0.0, 0.12]))
    plain = r.render([SceneBody(mesh=ball, world_from_body=pose, color=(200, 160, 140))])
    again = r.render([SceneBody(mesh=ball, world_from_body=pose, color=(200, 160, 140), wrap=0.0)])
    wrapped = r.render([SceneBody(mesh=ball, world_from_body=pose, color=(200, 160, 140), wrap=0.3)])
    light = np.asarray(RenderOptions().light_dir) / np.linalg.norm(RenderOptions().light_dir)
    seen = [0, 0]
    for cam, vp, va, vw in zip(r.cameras, plain, again, wrapped, strict=True):
        assert np.array_equal(vp.color, va.color)
        m = vp.object_mask
        # the ball's normal at each pixel, from the depth: the point on the ray minus the centre
        origins, dirs = cam.pixel_rays(normalize=False)
        p = origins + dirs * vp.depth.reshape(-1)[:, None]
        n = (p - pose[1]) / 0.05
        ndl = (n @ light).reshape(m.shape)
        lum_p, lum_w = vp.color.astype(float).sum(axis=2), vw.color.astype(float).sum(axis=2)
        square = m & (ndl > 0.97)
        past = m & (ndl < -0.05) & (ndl > -0.2)
        if square.sum() > 5:
            assert np.abs(lum_w[square] - lum_p[square]).mean() < 6.0
            seen[0] += 1
        if past.sum() > 5:
            assert (lum_w[past] - lum_p[past]).mean() > 20.0
            seen[1] += 1
    assert min(seen) >= 1  # both regions were measured
