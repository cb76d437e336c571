"""Pixels where an unmodelled occluder is seen (the segmenter's skin outside the object: the forearm) hide the
object in the pose's silhouette render, so the pose is not pushed away from where the arm covers it."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.dataset import MASK_OBJECT, MASK_OCCLUDER, decode_mask, encode_mask
from hmdo_geom.objpose.estimate import Pose, PoseSearchOptions, estimate_pose, pose_ious
from hmdo_geom.objpose.silhouette import SilhouetteRenderer
from hmdo_geom.transforms import rotvec_to_matrix

from .test_search import TINY, render_masks, scene  # noqa: F401  (the fixture)


def _arm_bands(masks: np.ndarray, frac: float = 0.35) -> np.ndarray:
    """A vertical band over the left ``frac`` of each view's silhouette box: an arm crossing in front."""
    bands = np.zeros_like(masks)
    for band, m in zip(bands, masks, strict=True):
        xs = np.flatnonzero(m.any(axis=0))
        band[:, xs[0]:xs[0] + int(frac * (xs[-1] - xs[0] + 1))] = True
    return bands


@pytest.fixture(scope="module")
def covered(scene):  # noqa: F811  (the imported fixture)
    cams, doll, R, t = scene
    masks = render_masks(cams, doll, R, t)
    arm = _arm_bands(masks)
    return cams, doll, R, t, masks & ~arm, arm


def test_mask_labels_round_trip_and_stay_binary_for_old_readers():
    obj = np.zeros((4, 5), bool)
    obj[1:3, 1:3] = True
    occ = np.zeros_like(obj)
    occ[:, 2:] = True
    img = encode_mask(obj, occ)
    assert img.dtype == np.uint8 and set(np.unique(img)) == {0, MASK_OCCLUDER, MASK_OBJECT}
    o, c = decode_mask(img)
    np.testing.assert_array_equal(o, obj)
    np.testing.assert_array_equal(c, occ & ~obj)  # the object wins where both are set
    np.testing.assert_array_equal(img > 127, obj)  # every reader thresholding at 127 sees the object only
    assert not decode_mask(encode_mask(obj))[1].any()


def test_occluded_pixels_make_the_true_pose_exact(covered):
    cams, doll, R, t, masks, arm = covered
    renderer = SilhouetteRenderer(doll)
    with_arm = pose_ious(renderer, cams, masks, R, t, occluded=arm)
    without = pose_ious(renderer, cams, masks, R, t)
    np.testing.assert_allclose(with_arm, 1.0, atol=1e-9)  # the render hides exactly what the arm hides
    assert without.max() < 0.9  # the arm's pixels count against the true pose when it is not known


def test_tracking_is_not_pushed_away_from_the_arm(covered):
    cams, doll, R, t, masks, arm = covered
    start = Pose(R=rotvec_to_matrix(np.array([0.0, 0.03, 0.0])) @ R, t=t + np.array([0.003, -0.002, 0.0]))
    o = PoseSearchOptions(population=60, iterations=3, **TINY)
    errs = {}
    for name, occ in (("arm", arm), ("none", None)):
        res = estimate_pose(cams, masks, doll, previous=start, options=o, seed=0, occluded=occ)
        errs[name] = 1000 * np.linalg.norm(res.t - t)
    # 128×96 views of a ~10 cm object: a pixel is ~4 mm at the object; with the arm known the search returns to
    # the truth within about a pixel; without, it slides away from the band
    assert errs["arm"] < 1.0 and errs["arm"] < 0.5 * errs["none"], errs
