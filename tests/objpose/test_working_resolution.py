"""The object pose at the pipeline's working resolution: a 4× downsample of the masks (1024×768 → 256×192, as
2048×1536 → 512×384) with the rig scaled by :meth:`Camera.scaled` gives the pose of the full-resolution masks."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.objpose.estimate import Pose, PoseSearchOptions, estimate_pose
from hmdo_geom.segment.resample import resample_mask
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.transforms import rotvec_to_matrix

from .test_search import chiral_object, render_masks


def _angle_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def frames():
    full = list(make_rig(SynthRigOptions(n_cameras=4), seed=0).scaled(0.5))  # 1024×768, with lens distortion
    work = [c.scaled(0.25) for c in full]  # 256×192
    doll = chiral_object()
    R = rotvec_to_matrix(np.array([0.3, -0.2, 2.0]))
    t = np.array([0.02, -0.01, 0.03])
    masks = render_masks(full, doll, R, t)
    small = np.stack([resample_mask(m, c.size_wh) for m, c in zip(masks, work, strict=True)])
    return full, work, masks, small, doll, R, t


def test_working_resolution_pose_equals_the_full_resolution_pose(frames):
    full, work, masks, small, doll, R, t = frames
    assert small.shape == (4, 192, 256)
    # a tracking frame from a previous pose 4° and 8 mm off (default options: the search levels are fractions
    # of a 512-wide mask, so both searches cast about as many rays)
    prev = Pose(R=rotvec_to_matrix(np.radians(4.0) * np.array([0.6, 0.0, 0.8])) @ R, t=t + [0.008, 0.0, 0.0])
    o = PoseSearchOptions()
    res_full = estimate_pose(full, masks, doll, previous=prev, options=o, seed=1)
    res_work = estimate_pose(work, small, doll, previous=prev, options=o, seed=1)
    assert res_full.ok and res_work.ok
    # one working pixel at the object's depth, metres (fx of the 256-wide camera)
    depth = float(np.median([c.world_to_cam(t[None])[0, 2] for c in work]))
    px_m = depth / work[0].K[0, 0]
    radius = float(np.linalg.norm(doll.vertices - doll.vertices.mean(0), axis=1).max())
    # the two poses agree to within half a working pixel (translation) and the rotation that moves the object's
    # rim by half a working pixel (measured: 0.7 mm, 0.3°); the do-nothing answer, the previous pose, is off by
    # about 3 working pixels and 2.6 rim pixels
    rim_deg = float(np.degrees(px_m / radius))
    assert np.linalg.norm(res_full.t - res_work.t) < px_m / 2, (res_full.t - res_work.t, px_m)
    assert _angle_deg(res_full.R, res_work.R) < rim_deg / 2
    assert np.linalg.norm(prev.t - t) > 2 * px_m and _angle_deg(prev.R, R) > 2 * rim_deg
    for res in (res_full, res_work):  # and both found the truth to within half a working pixel and a rim pixel
        assert np.linalg.norm(res.t - t) < px_m / 2 and _angle_deg(res.R, R) < rim_deg
    # the working-resolution mIoU is measured at its own size: about the full one's, less the boundary quantisation
    assert res_work.miou > res_full.miou - 0.05
