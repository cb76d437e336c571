"""Metrics against analytic cases: lens volume of two spheres, a sphere's disc silhouette, box/sphere depths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hmdo_geom import metrics
from hmdo_geom.camera import Camera
from hmdo_geom.mesh.primitives import box, icosphere


def _lens_volume(R: float, r: float, d: float) -> float:
    """Volume of the intersection of two balls of radii R, r whose centres are d apart (R - r < d < R + r)."""
    return math.pi * (R + r - d) ** 2 * (d * d + 2 * d * r - 3 * r * r + 2 * d * R + 6 * r * R - 3 * R * R) / (12 * d)


@pytest.mark.parametrize("d", [0.035, 0.045])
def test_intersection_volume_matches_lens(d):
    R, r = 0.03, 0.025
    a = icosphere(R, 5)
    b = icosphere(r, 5, center=(d, 0.0, 0.0))
    expect = _lens_volume(R, r, d) * 1e6  # cm³
    got = metrics.intersection_volume_cm3(a, b)  # 1 mm voxels
    # voxel centres sample the lens; (lens area × voxel / 2) would bound a systematic error at ~25 % for
    # 1 mm, but the errors of opposite sign cancel: measured 0.3 % and 0.6 % for these two lenses
    assert got == pytest.approx(expect, rel=0.02)
    assert metrics.intersection_volume_cm3(b, a) == pytest.approx(got, rel=1e-9)
    assert metrics.intersection_volume_cm3(a, b, block=1) == pytest.approx(got, abs=2e-3)  # voxel by voxel
    coarse = metrics.intersection_volume_cm3(a, b, voxel_mm=2.0)  # measured 1.3 % and 0.6 %
    assert coarse == pytest.approx(expect, rel=0.05)


def test_intersection_volume_disjoint_and_contained():
    a = icosphere(0.03, 4)
    assert metrics.intersection_volume_cm3(a, icosphere(0.01, 3, center=(0.1, 0, 0))) == 0.0
    inner = box((0.02, 0.02, 0.02))  # 8 cm³, inside the ball
    assert metrics.intersection_volume_cm3(a, inner, voxel_mm=1.0) == pytest.approx(8.0, rel=1e-6)
    with pytest.raises(ValueError, match="voxel_mm"):
        metrics.intersection_volume_cm3(a, inner, voxel_mm=0.0)


def _disc(size_wh, centre, radius):
    w, h = size_wh
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    return (u - centre[0]) ** 2 + (v - centre[1]) ** 2 <= radius**2


def test_mask_iou_sphere_against_analytic_disc():
    f, D, r = 400.0, 0.5, 0.05
    cam = Camera(name="c0", size_wh=(320, 240), K=[[f, 0, 159.5], [0, f, 119.5], [0, 0, 1]])
    sphere = icosphere(r, 4, center=(0.0, 0.0, D))
    rho = f * r / math.sqrt(D * D - r * r)  # the tangent cone's image radius, pixels
    disc = _disc(cam.size_wh, (159.5, 119.5), rho)
    iou = metrics.mask_iou(sphere, [cam], disc[None])
    assert iou.shape == (1,) and iou[0] > 0.985
    # a hand (box) in front of the right half hides it: the visible silhouette is the left half-disc
    hand = box((0.2, 0.2, 0.01), (0.1, 0.0, 0.3))
    u = np.arange(320)[None, :]
    left = disc & (u < 159.5)
    iou_occ = metrics.mask_iou(sphere, [cam], left[None], occluder=hand)
    assert iou_occ[0] > 0.98
    assert metrics.mask_iou(sphere, [cam], disc[None], occluder=hand)[0] == pytest.approx(0.5, abs=0.02)
    # masks at half resolution: the camera is rescaled to them (pixel centres move by the 0.5 px convention)
    half = cam.scaled(0.5)
    disc_half = _disc(half.size_wh, (half.K[0, 2], half.K[1, 2]), rho / 2)
    assert metrics.mask_iou(sphere, [cam], disc_half[None])[0] > 0.97
    # empty mask and nothing rendered: undefined (NaN); a sphere behind the camera renders nothing
    behind = icosphere(r, 2, center=(0, 0, -D))
    assert np.isnan(metrics.mask_iou(behind, [cam], np.zeros((1, 240, 320), bool))[0])
    assert metrics.mask_iou(behind, [cam], disc[None])[0] == 0.0
    with pytest.raises(ValueError, match="masks"):
        metrics.mask_iou(sphere, [cam, cam], disc[None])


def test_penetration_depth_both_ways():
    sphere = icosphere(0.05, 4)  # has a vertex at (0.05, 0, 0)
    hand = box((0.033, 0.04, 0.04), (0.047 + 0.0165, 0.0, 0.0))  # inner face 3 mm inside the sphere
    assert metrics.penetration_depth_mm(sphere, hand) == pytest.approx(3.0, abs=1e-3)
    assert metrics.penetration_depth_mm(sphere, hand, symmetric=False) == pytest.approx(3.0, abs=1e-3)
    # a fingertip (small sphere) pushed 3 mm into a flat face: no object vertex is inside the hand
    block = box((0.1, 0.1, 0.1))
    tip = icosphere(0.01, 3, center=(0.05 + 0.007, 0.0, 0.0))
    assert metrics.penetration_depth_mm(block, tip, symmetric=False) == 0.0
    assert metrics.penetration_depth_mm(block, tip) == pytest.approx(3.0, abs=1e-3)
    assert metrics.penetration_depth_mm(block, icosphere(0.01, 2, center=(0.2, 0, 0))) == 0.0


def test_vertex_and_joint_errors():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(100, 3)) * 0.05
    offsets = np.zeros((100, 3))
    offsets[:, 1] = np.linspace(0.0, 0.004, 100)  # 0..4 mm
    e = metrics.vertex_error_mm(truth + offsets, truth)
    assert e["mean"] == pytest.approx(2.0) and e["max"] == pytest.approx(4.0)
    assert e["rms"] == pytest.approx(np.sqrt(np.mean(np.linspace(0, 4, 100) ** 2)))
    assert e["n"] == 100
    r = metrics.vertex_error_mm(truth + offsets, truth, region=np.arange(50, 100))
    assert r["n"] == 50 and r["max"] == pytest.approx(4.0) and r["mean"] > e["mean"]
    mask = np.zeros(100, bool)
    mask[:10] = True
    assert metrics.vertex_error_mm(truth + offsets, truth, region=mask)["n"] == 10
    region = metrics.displaced_region(truth, truth + offsets, threshold_mm=1.0)
    np.testing.assert_array_equal(region, np.flatnonzero(np.linspace(0, 4, 100) > 1.0))
    with pytest.raises(ValueError, match="same shape"):
        metrics.vertex_error_mm(truth[:5], truth)
    joints = rng.normal(size=(4, 21, 3))
    j = metrics.joint_error_mm(joints + [0.003, 0.004, 0.0], joints)
    assert j["mean"] == pytest.approx(5.0) and len(j["per_joint"]) == 21


def test_jitter_of_constant_acceleration():
    fps = 30.0
    t = np.arange(10) / fps
    a = np.array([1.0, -2.0, 2.0])  # |a| = 3 m/s²
    x = 0.5 * t[:, None] ** 2 * a + np.array([0.1, 0.2, 0.3])
    assert metrics.jitter_acceleration(x, fps) == pytest.approx(3000.0, rel=1e-6)
    still = np.repeat(x[:1], 10, axis=0)[:, None]
    assert metrics.jitter_acceleration(still, fps) == 0.0
    with pytest.raises(ValueError, match="T >= 3"):
        metrics.jitter_acceleration(x[:2], fps)


def test_contact_ratio_and_fraction():
    obj = box((0.1, 0.1, 0.1))
    touching = icosphere(0.01, 2, center=(0.059, 0.0, 0.0))  # 1 mm from the face
    away = icosphere(0.01, 2, center=(0.09, 0.0, 0.0))
    frac = metrics.hand_contact_fraction(obj, touching, threshold_mm=2.0)
    assert 0.0 < frac < 0.2
    assert metrics.hand_contact_fraction(obj, away) == 0.0
    assert metrics.contact_ratio([obj] * 3, [touching, away, touching]) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="same number of frames"):
        metrics.contact_ratio([obj], [touching, away])


def test_mask_iou_agrees_with_the_synthetic_renderer():
    """mask_iou's ray-cast silhouette matches RigRenderer's object masks (distorted cameras, hand occlusion)."""
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    rig = make_rig(SynthRigOptions(n_cameras=3), seed=0)
    doll = make_doll("rabbit", seed=0, target_vertices=6000)
    lo, hi = doll.bounds()
    hand = icosphere(0.03, 3, center=(hi[0], 0.0, 0.5 * (lo[2] + hi[2])))  # a "fist" over the belly
    views = RigRenderer(rig, RenderOptions(scale=0.125, noise_sigma=0.0, shadows=False)).render(
        [SceneBody(mesh=doll), SceneBody(mesh=hand, instance_id=2)])
    masks = np.stack([v.object_mask for v in views])
    iou = metrics.mask_iou(doll, rig.cameras, masks, occluder=hand)  # full-size cameras, rescaled to the masks
    assert np.all(iou > 0.99)  # same pixel-centre and distortion conventions: identical up to edge pixels
    assert metrics.mask_iou(doll, rig.cameras, masks).min() < 0.95  # the hand does hide part of it
    shifted = doll.transformed(np.eye(3), np.array([0.01, 0.0, 0.0]))
    assert np.all(metrics.mask_iou(shifted, rig.cameras, masks, occluder=hand) < iou - 0.03)


def test_intersection_grid_offset_is_noise_only():
    """Shifting the voxel grid changes the lens volume by discretisation noise only; bad offsets raise."""
    R, r, d = 0.03, 0.025, 0.045
    a, b = icosphere(R, 5), icosphere(r, 5, center=(d, 0.0, 0.0))
    expect = _lens_volume(R, r, d) * 1e6
    vols = [metrics.intersection_volume_cm3(a, b, grid_offset=g) for g in ((0, 0, 0), (0.5, 0.5, 0.5), (0.2, 0.7, 0.4))]
    assert all(v == pytest.approx(expect, rel=0.02) for v in vols)
    assert len(set(vols)) > 1  # the grid did move
    for bad in ((1.0, 0, 0), (-0.1, 0, 0), (0.5, 0.5)):
        with pytest.raises(ValueError, match="grid_offset"):
            metrics.intersection_volume_cm3(a, b, grid_offset=bad)


def test_folded_vertices_finds_turned_over_faces():
    s = icosphere(0.05, 2)
    v = s.vertices
    assert metrics.folded_vertices(v, v * 1.3 + 0.01, s.faces).size == 0  # scaling and moving fold nothing
    k = int(np.argmax(v[:, 0]))
    pushed = v.copy()
    pushed[k] = -0.5 * v[k]  # through the centre to the far side: its fan of faces turns over
    ids = metrics.folded_vertices(v, pushed, s.faces)
    fan = np.unique(s.faces[np.any(s.faces == k, axis=1)].ravel())
    assert k in ids and set(ids) <= set(fan)  # only faces of k can turn; most of its fan does
    n0 = np.cross(v[s.faces[:, 1]] - v[s.faces[:, 0]], v[s.faces[:, 2]] - v[s.faces[:, 0]])
    n1 = np.cross(pushed[s.faces[:, 1]] - pushed[s.faces[:, 0]], pushed[s.faces[:, 2]] - pushed[s.faces[:, 0]])
    np.testing.assert_array_equal(ids, np.unique(s.faces[np.einsum("ij,ij->i", n0, n1) < 0].ravel()))
    with pytest.raises(ValueError, match="faces"):
        metrics.folded_vertices(v, pushed, s.faces + len(v))
