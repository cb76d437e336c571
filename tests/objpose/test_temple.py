"""Real silhouettes: the Middlebury templeSparseRing views, a visual hull, and a displaced pose recovered."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hmdo_geom.objpose.estimate import PoseSearchOptions, estimate_pose, pose_miou
from hmdo_geom.objpose.hull import read_middlebury, threshold_silhouettes, visual_hull

BOX = (np.array([-0.073568, 0.021728, -0.012445]), np.array([0.028855, 0.181892, 0.062736]))  # README.txt


@pytest.fixture(scope="module")
def temple(shared_data):
    folder = shared_data / "multiview" / "templeSparseRing"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    cams, images = read_middlebury(folder)
    masks = threshold_silhouettes(images, cams, box=BOX)
    return cams, masks, visual_hull(cams, masks, *BOX, resolution=64)


def test_visual_hull_reproduces_the_real_silhouettes(temple):
    cams, masks, hull = temple
    assert len(cams) == 16 and masks.shape == (16, 480, 640)
    lo, hi = hull.vertices.min(0), hull.vertices.max(0)
    assert np.all(lo > BOX[0] - 0.01) and np.all(hi < BOX[1] + 0.01)
    # the hull lies inside every silhouette cone, so its re-projection covers most of each mask
    assert pose_miou(cams, masks, hull, np.eye(3), np.zeros(3)) > 0.9


def test_search_recovers_a_known_displacement_against_real_silhouettes(temple):
    cams, masks, hull = temple
    centre = 0.5 * (BOX[0] + BOX[1])
    G_R = Rotation.from_rotvec([0.2, -0.3, 0.25]).as_matrix()
    G_t = centre + np.array([0.01, -0.02, 0.015])
    template = hull.transformed(G_R.T, -G_R.T @ G_t)  # its true world_from_object is G
    scale = 0.125  # 80×60 views
    small = [c.scaled(scale) for c in cams]
    m = np.stack([cv2.resize(x.astype(np.float32), small[0].size_wh, interpolation=cv2.INTER_AREA) > 0.5
                  for x in masks])
    # rotation box ±40° about a prior (the temple is nearly symmetric under a half turn seen from above)
    o = PoseSearchOptions(population=100, iterations=10, rotation_prior_rotvec=(0.0, 0.0, 0.0), rotation_box_deg=40,
                          coarse_scale=0.25, search_scale=0.5, refine_scale=1.0, refine_evaluations=60,
                          level_width=None)
    res = estimate_pose(small, m, template, options=o, seed=0)
    deg = np.degrees(Rotation.from_matrix(res.R.T @ G_R).magnitude())
    mm = 1000 * np.linalg.norm(res.t - G_t)
    assert res.ok and res.miou > 0.85, res.miou
    assert deg < 3 and mm < 3, (deg, mm)
