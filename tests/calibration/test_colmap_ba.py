"""The rig bundle adjustment in pycolmap (board as the world, constant corner points, a rig pose per
frame) against ours (scipy LM): both recover an exactly observed rig from a perturbed start, and agree."""

import numpy as np
import pytest

from calibration.boards import Board
from calibration.bundle import BundleBackend, BundleOptions, Observations, adjust_rig
from calibration.colmap_ba import build_reconstruction
from calibration.diagnostics import compare_rigs
from hmdo_geom.rig import Rig
from hmdo_geom.synth.board import board_trajectory
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.transforms import compose, invert, rotvec_to_matrix

BOARD = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)


def _problem(noise_px: float = 0.0, seed: int = 0):
    """A 4-camera rig (k3 = 0), 24 board poses, the corners every camera sees (20 px inside the image)."""
    rig = make_rig(SynthRigOptions(n_cameras=4, elevation_range_deg=(35.0, 60.0)), seed=seed).scaled(0.25)
    poses = board_trajectory(BOARD, 24, center=(0, 0, 0.15), spread=0.2, max_tilt_deg=35, seed=seed, min_height=0.0)
    rng = np.random.default_rng(seed)
    P = BOARD.corner_points()
    rows = {"cam": [], "frame": [], "point": [], "uv": []}
    for ci, cam in enumerate(rig):
        for k, (R, t) in enumerate(poses):
            uv, z = cam.project(P @ R.T + t)
            ok = (z > 0) & cam.in_image(uv, margin=20)
            if ok.sum() < 8 or (cam.R @ R[:, 2]) @ (cam.R @ (R @ P.mean(0) + t) + cam.t) <= 0:
                continue
            ids = np.nonzero(ok)[0]
            rows["cam"] += [ci] * len(ids)
            rows["frame"] += [k] * len(ids)
            rows["point"] += ids.tolist()
            rows["uv"].append(uv[ids] + rng.normal(0, noise_px, (len(ids), 2)))
    obs = Observations(cam=np.array(rows["cam"]), frame=np.array(rows["frame"]), point=np.array(rows["point"]),
                       uv=np.concatenate(rows["uv"]))
    root = rig[0]
    cam_from_rig = {c.name: compose((c.R, c.t), invert(root.R, root.t)) for c in rig}
    rig_from_board = {k: compose((root.R, root.t), p) for k, p in enumerate(poses) if k in set(obs.frame.tolist())}
    return rig, cam_from_rig, rig_from_board, obs


def _perturbed(rig, cam_from_rig, rig_from_board, seed=1):
    rng = np.random.default_rng(seed)
    cams = []
    for c in rig:
        K = c.K.copy()
        K[0, 0] *= 1.01
        K[1, 1] *= 0.99
        K[:2, 2] += rng.uniform(-3, 3, 2)
        cams.append(type(c)(name=c.name, size_wh=c.size_wh, K=K, dist=c.dist * 0.8, R=np.eye(3), t=np.zeros(3)))
    turn = lambda: rotvec_to_matrix(rng.normal(0, 0.01, 3))  # noqa: E731
    cfr = {n: (turn() @ R, t + rng.normal(0, 0.005, 3)) if n != rig.names[0] else (R, t)
           for n, (R, t) in cam_from_rig.items()}
    rfb = {k: (turn() @ R, t + rng.normal(0, 0.005, 3)) for k, (R, t) in rig_from_board.items()}
    return cams, cfr, rfb


def _in_world(res, rig_true):
    """The adjusted rig expressed in the true world (its root camera's true pose)."""
    root = rig_true[0]
    return Rig(cameras=tuple(c.with_pose(*compose((c.R, c.t), (root.R, root.t))) for c in res.rig))


@pytest.mark.parametrize("backend", [BundleBackend.PYCOLMAP, BundleBackend.SCIPY])
def test_backend_recovers_exact_rig(backend):
    rig, cfr, rfb, obs = _problem()
    cams, cfr0, rfb0 = _perturbed(rig, cfr, rfb)
    res = adjust_rig(cams, cfr0, rfb0, obs, BOARD, root=rig.names[0],
                     options=BundleOptions(backend=backend, fix_k3=True))
    assert res.success and res.rms_px < 1e-4, res.message
    s = compare_rigs(_in_world(res, rig), rig).summary()
    assert s["max_rotation_deg"] < 1e-4 and s["max_center_mm"] < 1e-3 and s["max_principal_px"] < 1e-3
    for a, b in zip(res.rig, rig, strict=True):
        assert np.allclose(a.dist[:4], b.dist[:4], atol=1e-6)


def test_backends_agree_with_noise():
    """Same model, same robust loss and outlier rounds: the two solvers land on the same rig."""
    rig, cfr, rfb, obs = _problem(noise_px=0.1)
    cams, cfr0, rfb0 = _perturbed(rig, cfr, rfb)
    out = {b: adjust_rig(cams, cfr0, rfb0, obs, BOARD, root=rig.names[0], options=BundleOptions(backend=b, fix_k3=True))
           for b in BundleBackend}
    a, b = out[BundleBackend.PYCOLMAP], out[BundleBackend.SCIPY]
    assert abs(a.rms_px - b.rms_px) < 1e-3 and 0.07 < a.rms_px < 0.15
    d = compare_rigs(_in_world(a, rig), _in_world(b, rig)).summary()
    assert d["max_rotation_deg"] < 2e-3 and d["max_center_mm"] < 0.02 and d["max_principal_px"] < 0.05


def test_reconstruction_layout():
    """One COLMAP frame per board pose, one image per (camera, frame), board corners as constant points."""
    rig, cfr, rfb, obs = _problem()
    rec, image_of = build_reconstruction(list(rig), cfr, rfb, obs, BOARD, root=rig.names[0])
    n_views = len(set(zip(obs.cam.tolist(), obs.frame.tolist(), strict=True)))
    assert rec.num_frames() == len(rfb) and rec.num_images() == len(image_of) == n_views
    assert rec.num_points3D() == len(np.unique(obs.point)) and rec.compute_num_observations() == len(obs.cam)
    assert rec.compute_mean_reprojection_error() < 1e-6  # conventions (pixel origin, poses) line up exactly


def test_pixel_origin_round_trip_is_exact():
    """COLMAP's half-pixel shift goes through hmdo_geom.conventions both ways and loses nothing.

    ``x + 0.5 - 0.5`` is exact in float64 unless ``x + 0.5`` crosses a power of two (a corner at 127.63 px
    becomes 128.13: one bit of its mantissa goes, 1.4e-14 px): the rig's intrinsics and every coordinate on a
    2^-20 px grid come back bit for bit, any corner within one ulp — through the parameter converters and
    through a pycolmap reconstruction.
    """
    from calibration.colmap_ba import colmap_opencv_params, opencv_intrinsics_from_colmap
    from hmdo_geom.conventions import colmap_from_opencv_pixels, opencv_from_colmap_pixels

    rig, cfr, rfb, obs = _problem()
    rec, image_of = build_reconstruction(list(rig), cfr, rfb, obs, BOARD, root=rig.names[0])
    for i, cam in enumerate(rig):
        p = colmap_opencv_params(cam)
        np.testing.assert_array_equal(p[2:4], cam.K[:2, 2] + 0.5)
        np.testing.assert_array_equal(np.asarray(rec.camera(i + 1).params), p)
        K, dist = opencv_intrinsics_from_colmap(np.asarray(rec.camera(i + 1).params))
        np.testing.assert_array_equal(K, cam.K)
        np.testing.assert_array_equal(dist[:4], np.pad(cam.dist, (0, 4))[:4])
    (ci, f), image_id = next(iter(image_of.items()))
    rows = np.nonzero((obs.cam == ci) & (obs.frame == f))[0]
    kp = np.array([p2d.xy for p2d in rec.image(image_id).points2D])
    np.testing.assert_array_max_ulp(opencv_from_colmap_pixels(kp), obs.uv[rows], maxulp=1)
    grid = np.round(np.random.default_rng(0).uniform(-10, 4096, (1000, 2)) * 2**20) / 2**20
    np.testing.assert_array_equal(opencv_from_colmap_pixels(colmap_from_opencv_pixels(grid)), grid)
