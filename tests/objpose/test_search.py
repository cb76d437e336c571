"""The genetic pose search on a tiny synthetic scene: recovery, determinism by seed, tracking, failures."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.mesh.primitives import box
from hmdo_geom.mesh.rays import RayCaster
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.objpose.estimate import Pose, PoseSearchOptions, estimate_pose
from hmdo_geom.objpose.ga import roulette_weights, sample_uniform_rotations, triangulate_centroids
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.transforms import rotvec_to_matrix

TINY = dict(coarse_scale=0.25, search_scale=0.5, tracking_scale=0.5, refine_scale=1.0, tracking_refine_scale=1.0,
            refine_evaluations=60, tracking_refine_evaluations=60, level_width=None)


def chiral_object() -> TriMesh:
    """Three boxes along x, y and z from different ends: no rotation maps its silhouettes onto themselves."""
    parts = [box((0.14, 0.04, 0.04), (0.0, 0.0, 0.02)), box((0.04, 0.10, 0.04), (0.05, 0.03, 0.02)),
             box((0.04, 0.04, 0.09), (-0.05, 0.0, 0.045))]
    v = np.concatenate([p.vertices for p in parts])
    f = np.concatenate([p.faces + 8 * i for i, p in enumerate(parts)])
    return TriMesh(vertices=v, faces=f)


@pytest.fixture(scope="module")
def scene():
    rig = make_rig(SynthRigOptions(n_cameras=4, distortion=False), seed=0).scaled(1 / 16)  # 128×96
    doll = chiral_object()
    R = rotvec_to_matrix(np.array([0.3, -0.2, 2.0]))
    t = np.array([0.02, -0.01, 0.03])
    return list(rig), doll, R, t


def render_masks(cams, mesh, R, t):
    """(V, H, W) bool silhouettes of `mesh` posed by (R, t) in each camera, ray cast at the pixel centres."""
    caster = RayCaster(mesh)
    out = []
    for c in cams:
        o, d = c.pixel_rays(normalize=False)
        out.append(caster.cast(o, d, world_from_body={0: (R, t)}).hit.reshape(c.size_wh[1], c.size_wh[0]))
    return np.stack(out)


def _errors(res, R, t):
    cos = (np.trace(res.R.T @ R) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1))), 1000 * np.linalg.norm(res.t - t)


def test_uniform_rotations_cover_so3_and_roulette_prefers_small_loss():
    rv = sample_uniform_rotations(20000, np.random.default_rng(0))
    ang = np.linalg.norm(rv, axis=1)
    # Haar measure: the angle has density (1 − cos θ) / π on [0, π]; its mean is π/2 + 2/π
    assert abs(ang.mean() - (np.pi / 2 + 2 / np.pi)) < 0.02
    w = roulette_weights(np.array([0.1, 0.2, 0.5, 0.9]), 0.3)
    assert np.isclose(w.sum(), 1) and np.all(np.diff(w) < 0)


def test_centroids_triangulate_near_the_object(scene):
    cams, doll, R, t = scene
    masks = render_masks(cams, doll, R, t)
    c = triangulate_centroids(cams, masks)
    centre = R @ (0.5 * (doll.vertices.min(0) + doll.vertices.max(0))) + t
    assert np.linalg.norm(c - centre) < 0.03  # silhouette centroids are not the box centre's image


def test_ga_recovers_a_known_pose_deterministically_by_seed(scene):
    cams, doll, R, t = scene
    masks = render_masks(cams, doll, R, t)
    o = PoseSearchOptions(population=150, iterations=10, **TINY)
    a = estimate_pose(cams, masks, doll, options=o, seed=3)
    b = estimate_pose(cams, masks, doll, options=o, seed=3)
    assert a.ok and a.reason == ""
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.t, b.t)
    deg, mm = _errors(a, R, t)
    assert a.miou > 0.9, (a.miou, deg, mm)
    assert deg < 5 and mm < 5, (deg, mm)
    assert a.n_evaluations >= 150 * 11


def test_plain_ga_and_cma_also_find_the_pose(scene):
    cams, doll, R, t = scene
    masks = render_masks(cams, doll, R, t)
    for method in ("ga", "cma"):
        res = estimate_pose(cams, masks, doll, options=PoseSearchOptions(population=150, iterations=10,
                                                                         method=method, **TINY), seed=1)
        deg, mm = _errors(res, R, t)
        assert res.miou > 0.8 and deg < 10 and mm < 10, (method, res.miou, deg, mm)


def test_non_initial_step_tracks_a_small_motion(scene):
    cams, doll, R, t = scene
    dR = rotvec_to_matrix(np.array([0.0, 0.03, 0.05]))
    R1, t1 = dR @ R, t + np.array([0.006, -0.004, 0.002])
    masks = render_masks(cams, doll, R1, t1)
    o = PoseSearchOptions(tracking_population=120, tracking_iterations=1, **TINY)
    res = estimate_pose(cams, masks, doll, previous=Pose(R=R, t=t), options=o, seed=0)
    deg, mm = _errors(res, R1, t1)
    deg0 = np.degrees(np.linalg.norm(np.array([0.0, 0.03, 0.05])))
    assert deg < 1.5 < deg0 and mm < 3, (deg, mm)
    assert res.n_evaluations < 400  # one generation after the first, plus the refinement


def test_empty_masks_give_a_result_with_a_reason(scene):
    cams, doll, _, _ = scene
    w, h = cams[0].size_wh
    res = estimate_pose(cams, np.zeros((len(cams), h, w), bool), doll, options=PoseSearchOptions(population=10))
    assert not res.ok and "too few views" in res.reason and np.isnan(res.t).all()
    with pytest.raises(ValueError, match="masks"):
        estimate_pose(cams, np.zeros((2, h, w), bool), doll)


def test_level_width_scales_the_levels_to_the_masks_width(scene):
    cams, doll, R, t = scene
    masks = render_masks(cams, doll, R, t)
    w = cams[0].size_wh[0]
    base = dict(TINY, population=30, iterations=2, flip_check=False)
    a = estimate_pose(cams, masks, doll, options=PoseSearchOptions(**base), seed=2)
    # the same levels given as fractions of a mask twice as wide: identical search, identical result
    half = {k: v / 2 if k.endswith("_scale") else v for k, v in base.items()}
    b = estimate_pose(cams, masks, doll, options=PoseSearchOptions(**(half | {"level_width": 2 * w})), seed=2)
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.t, b.t)
    with pytest.raises(ValueError, match="level_width"):
        PoseSearchOptions(level_width=0)


def test_poses_measured_in_one_pass_equal_separate_measurements(scene):
    """pose_ious of P poses at once (one frame preparation, union ROI) equals P separate calls exactly, and
    estimate_pose's also_measure reports the derived poses' IoUs."""
    from hmdo_geom.objpose.estimate import pose_ious
    from hmdo_geom.objpose.silhouette import SilhouetteRenderer

    cams, doll, R, t = scene
    masks = render_masks(cams, doll, R, t)
    renderer = SilhouetteRenderer(doll)
    Rs = np.stack([R, rotvec_to_matrix(np.array([0.0, 0.1, 0.0])) @ R, R])
    ts = np.stack([t, t + [0.004, 0.0, 0.0], t + [0.3, 0.0, 0.0]])  # the last projects outside some views
    together = pose_ious(renderer, cams, masks, Rs, ts)
    assert together.shape == (3, len(cams))
    for p in range(3):
        assert np.array_equal(together[p], pose_ious(renderer, cams, masks, Rs[p], ts[p]), equal_nan=True)
    assert np.allclose(together[0], 1.0, atol=0.02) and together[1].mean() < together[0].mean()
    o = PoseSearchOptions(tracking_population=60, tracking_iterations=1, **TINY)
    shifted = []
    res = estimate_pose(cams, masks, doll, previous=Pose(R=R, t=t), options=o, seed=0,
                        also_measure=lambda R_, t_: shifted.append(1) or [Pose(R=R_, t=t_ + [0.004, 0, 0])])
    assert shifted == [1] and len(res.extra_ious) == 1
    ref = pose_ious(renderer, cams, masks, res.R, res.t + [0.004, 0, 0], views=np.isfinite(res.ious))
    assert np.array_equal(res.extra_ious[0], ref, equal_nan=True)


def test_final_half_resolution_refinement_makes_tracking_more_precise():
    # 512×384 views, the default levels: the refinement at 1/8 leaves the pose a coarse pixel off (~2 mm here);
    # the final refinement at 1/2 must bring every draw closer, and the mean error down by a quarter at least
    cams = list(make_rig(SynthRigOptions(n_cameras=4, distortion=False), seed=0).scaled(1 / 4))
    doll = chiral_object()
    t = np.array([0.02, -0.01, 0.03])
    errs = {0: [], 30: []}
    for seed in range(4):
        rv = np.array([0.3, -0.2, 2.0]) + 0.1 * seed
        R = rotvec_to_matrix(rv)
        masks = render_masks(cams, doll, R, t)
        prev = Pose(R=rotvec_to_matrix(rv + 0.015), t=t + np.array([0.003, -0.002, 0.002]))
        for n in errs:
            res = estimate_pose(cams, masks, doll, previous=prev, options=PoseSearchOptions(final_evaluations=n),
                                seed=seed)
            errs[n].append(_errors(res, R, t))
    none, final = np.array(errs[0]), np.array(errs[30])
    assert (final[:, 1] < none[:, 1]).all()
    assert final.mean(axis=0)[0] < 0.8 * none.mean(axis=0)[0] and final.mean(axis=0)[1] < 0.75 * none.mean(axis=0)[1]
