import cv2
import numpy as np
import pytest

from hmdo_geom.camera import Camera, distort_normalized, project_points, stack_cameras, undistort_normalized
from hmdo_geom.conventions import (
    colmap_K_from_opencv,
    opencv_cam_from_opengl_cam_pose,
    opencv_K_from_colmap,
    opengl_cam_from_opencv_cam_pose,
)
from hmdo_geom.synth.rig import make_rig
from hmdo_geom.transforms import compose, invert, is_rotation, look_at, matrix_to_rotvec, rotvec_to_matrix

DISTS = {
    0: np.zeros(0),
    4: np.array([-0.1, 0.05, 1e-3, -2e-3]),
    5: np.array([-0.1, 0.05, 1e-3, -2e-3, 0.01]),
    8: np.array([-0.1, 0.05, 1e-3, -2e-3, 0.01, 0.02, -0.01, 0.005]),
    12: np.array([-0.1, 0.05, 1e-3, -2e-3, 0.01, 0.02, -0.01, 0.005, 1e-3, -1e-3, 2e-3, -5e-4]),
}


def _camera(dist, rng):
    R = rotvec_to_matrix(rng.normal(size=3) * 0.3)
    K = np.array([[2320.0, 0, 1030.2], [0, 2318.5, 770.4], [0, 0, 1]])
    return Camera(name="c", size_wh=(2048, 1536), K=K, dist=dist, R=R, t=np.array([0.02, -0.05, 0.7]))


@pytest.mark.parametrize("n_dist", sorted(DISTS))
def test_projection_matches_cv2(n_dist):
    rng = np.random.default_rng(n_dist)
    cam = _camera(DISTS[n_dist], rng)
    pts = rng.uniform(-0.2, 0.2, size=(500, 3))
    uv, z = cam.project(pts)
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(cam.R)[0], cam.t, cam.K, cam.dist if n_dist else None)
    assert np.all(z > 0)
    np.testing.assert_allclose(uv, ref[:, 0, :], atol=1e-9, rtol=0)


def test_many_cameras_at_once_equal_one_by_one():
    rig = make_rig(seed=3)
    pts = np.random.default_rng(0).uniform(-0.2, 0.2, size=(300, 3)) + [0, 0, 0.15]
    uv, z = project_points(pts, *stack_cameras(rig.cameras))
    assert uv.shape == (10, 300, 2) and z.shape == (10, 300)
    for i, cam in enumerate(rig):
        ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(cam.R)[0], cam.t, cam.K, cam.dist)
        np.testing.assert_allclose(uv[i], ref[:, 0], atol=1e-9, rtol=0)
        np.testing.assert_allclose(z[i], cam.world_to_cam(pts)[:, 2])


def test_undistort_inverts_distort_and_agrees_with_cv2():
    rng = np.random.default_rng(1)
    cam = _camera(DISTS[5], rng)
    xy = rng.uniform(-0.4, 0.4, size=(1000, 2))
    for dist in DISTS.values():  # every model, thin prism and rational terms included
        back = undistort_normalized(distort_normalized(xy, dist), dist)
        np.testing.assert_allclose(back, xy, atol=1e-12)
    uv = rng.uniform(0, 2000, size=(200, 2))
    ref = cv2.undistortPoints(uv[:, None], cam.K, cam.dist, None, np.eye(3), np.eye(3),
                              (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))[:, 0]
    np.testing.assert_allclose(cam.undistort_pixels(uv), ref, atol=1e-8)


def test_pixel_rays_hit_the_points_they_came_from():
    rng = np.random.default_rng(2)
    cam = _camera(DISTS[5], rng)
    pts = rng.uniform(-0.2, 0.2, size=(100, 3))
    uv, z = cam.project(pts)
    o, d = cam.pixel_rays(uv, normalize=False)
    np.testing.assert_allclose(o + d * z[:, None], pts, atol=1e-9)
    o, d = cam.pixel_rays(uv)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    full_o, full_d = cam.scaled(1 / 64).pixel_rays()
    assert full_d.shape == (32 * 24, 3)


def test_cached_pixel_grid_rays_equal_uncached_bit_for_bit():
    from dataclasses import replace

    import hmdo_geom.camera as camera_mod

    rng = np.random.default_rng(5)
    cam = _camera(DISTS[8], rng).scaled(1 / 16)  # 128×96, 8 distortion coefficients
    camera_mod.clear_pixel_grid_cache()
    uv = cam.pixel_grid().reshape(-1, 2)
    ref_o, ref_d = cam.pixel_rays(uv, normalize=False)  # explicit pixels: never cached
    o1, d1 = cam.pixel_rays(normalize=False)  # computes and caches
    o2, d2 = cam.pixel_rays(normalize=False)  # from the cache
    assert np.array_equal(d1, ref_d) and np.array_equal(d2, ref_d) and np.array_equal(o2, ref_o)
    # the cache is keyed by intrinsics and size, not the pose: a moved camera rotates the same grid
    moved = cam.with_pose(rotvec_to_matrix(np.array([0.1, -0.3, 0.2])), np.array([0.1, 0.0, 0.4]))
    assert np.array_equal(moved.pixel_rays()[1], moved.pixel_rays(uv)[1])
    # other intrinsics (a changed distortion, another size) are other entries, never a stale grid
    other = replace(cam, dist=cam.dist * 0.5)
    assert np.array_equal(other.pixel_rays()[1], other.pixel_rays(uv)[1])
    assert not np.array_equal(other.pixel_rays()[1], cam.pixel_rays()[1])
    half = cam.scaled(0.5)
    assert np.array_equal(half.pixel_rays()[1], half.pixel_rays(half.pixel_grid().reshape(-1, 2))[1])
    # a full cache evicts the least recently used grid and stays within its byte budget
    budget = camera_mod.GRID_CACHE_BYTES
    try:
        camera_mod.GRID_CACHE_BYTES = 2 * 128 * 96 * 16
        camera_mod.clear_pixel_grid_cache()
        for c in (cam, other, half, cam):
            c.pixel_rays()
        assert sum(a.nbytes for a in camera_mod._GRIDS.values()) <= camera_mod.GRID_CACHE_BYTES
        assert np.array_equal(cam.pixel_rays()[1], cam.pixel_rays(uv)[1])
    finally:
        camera_mod.GRID_CACHE_BYTES = budget
        camera_mod.clear_pixel_grid_cache()


def test_scaled_camera_keeps_pixel_centres():
    cam = _camera(DISTS[0], np.random.default_rng(4))
    small = cam.scaled(0.25)
    assert small.size_wh == (512, 384)
    p = np.array([[0.01, 0.02, 0.0]])
    uv, _ = cam.project(p)
    uv_s, _ = small.project(p)
    # a full-res pixel centre u maps to (u + 0.5) * s - 0.5
    np.testing.assert_allclose(uv_s, (uv + 0.5) * 0.25 - 0.5, atol=1e-9)


def test_camera_validation():
    K = np.diag([100.0, 100.0, 1.0])
    with pytest.raises(ValueError, match="focal"):
        Camera(name="c", size_wh=(10, 10), K=np.diag([-100.0, 100.0, 1.0]))
    with pytest.raises(ValueError, match="not a rotation"):
        Camera(name="c", size_wh=(10, 10), K=K, R=np.diag([1.0, 1.0, 1.1]))
    with pytest.raises(ValueError, match="dist"):
        Camera(name="c", size_wh=(10, 10), K=K, dist=np.zeros(6))


def test_transforms():
    rng = np.random.default_rng(5)
    rv = rng.normal(size=(50, 3))
    rv *= (np.pi * 0.99 / np.maximum(np.linalg.norm(rv, axis=1), np.pi * 0.99))[:, None]
    R = rotvec_to_matrix(rv)
    for i in range(50):
        assert is_rotation(R[i])
        np.testing.assert_allclose(R[i], cv2.Rodrigues(rv[i])[0], atol=1e-12)
    np.testing.assert_allclose(matrix_to_rotvec(R), rv, atol=1e-9)
    np.testing.assert_allclose(rotvec_to_matrix(np.array([1e-12, 0, 0])), np.eye(3), atol=1e-11)
    a = (R[0], rng.normal(size=3))
    b = (R[1], rng.normal(size=3))
    Ri, ti = invert(*compose(a, b))
    Rc, tc = compose(invert(*b), invert(*a))
    np.testing.assert_allclose(Ri, Rc, atol=1e-12)
    np.testing.assert_allclose(ti, tc, atol=1e-12)
    Rl, tl = look_at([1.0, 0, 0.5], [0, 0, 0.5])
    np.testing.assert_allclose(Rl @ [0, 0, 0.5] + tl, [0, 0, 1.0], atol=1e-12)  # target straight ahead
    assert (Rl @ [0, 0, 1.0])[1] < 0  # world up appears as image up (−y)


def test_conventions_round_trip():
    K = np.array([[500.0, 0, 319.5], [0, 500, 239.5], [0, 0, 1]])
    Kc = colmap_K_from_opencv(K)
    assert Kc[0, 2] == 320.0 and Kc[1, 2] == 240.0
    np.testing.assert_array_equal(opencv_K_from_colmap(Kc), K)
    R, t = look_at([0.5, 0.2, 0.4], [0, 0, 0])
    Rg, tg = opengl_cam_from_opencv_cam_pose(R, t)
    # OpenGL cameras look down −z: the target is at negative z in the OpenGL frame
    assert (Rg @ np.zeros(3) + tg)[2] < 0
    R2, t2 = opencv_cam_from_opengl_cam_pose(Rg, tg)
    np.testing.assert_allclose(R2, R)
    np.testing.assert_allclose(t2, t)
