"""Masks at the pipeline's working resolution: segmenting the area-averaged images gives the full-resolution
mask downsampled, up to the boundary; mask resampling keeps a view's shape and refuses another view's."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.segment.classical import ClassicalOptions, iou, segment_classical
from hmdo_geom.segment.resample import resample_mask, working_image, working_scale, working_size


@pytest.fixture(scope="module")
def scene_512():
    """The conftest's two-sphere doll and finger, rendered at 1/4 scale (512×384), 2 cameras."""
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    from .conftest import finger, two_sphere_doll

    rig = make_rig(SynthRigOptions(n_cameras=2, distortion=False), seed=0)
    renderer = RigRenderer(rig, RenderOptions(scale=0.25, seed=3))
    doll = two_sphere_doll()
    hand_pose = (np.eye(3), np.array([0.03, -0.02, 0.1]))
    views = renderer.render([SceneBody(mesh=doll, instance_id=1), SceneBody(mesh=finger(), instance_id=2,
                                                                              world_from_body=hand_pose)])
    return {"doll": doll, "views": views, "plates": renderer.background_plates()}


def _band(mask: np.ndarray, radius: int) -> np.ndarray:
    """Pixels within ``radius`` of the boundary of ``mask``."""
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    m = mask.astype(np.uint8)
    return cv2.dilate(m, k).astype(bool) & ~cv2.erode(m, k).astype(bool)


def test_working_resolution_mask_is_the_full_mask_downsampled_up_to_the_boundary(scene_512):
    opts = ClassicalOptions(object_colors=scene_512["doll"].vertex_colors)
    for view, plate in zip(scene_512["views"], scene_512["plates"], strict=True):
        full = segment_classical(view.color, plate, opts)
        work = segment_classical(working_image(view.color, 0.5), working_image(plate, 0.5), opts)
        ref = resample_mask(full, (work.shape[1], work.shape[0]))
        assert work.shape == (192, 256) and ref.sum() > 300, view.camera
        # every disagreement lies within 2 working pixels of the downsampled full-resolution boundary (an empty
        # or shifted mask would put hundreds of pixels outside that band)
        differ = work ^ ref
        assert not (differ & ~_band(ref, 2)).any(), view.camera
        assert iou(work, ref) > 0.9, view.camera
        # and about as good a mask of the object: its IoU with the true mask at the working size is lower by less
        # than half the boundary's share of the object (perimeter / area): half a pixel of boundary, where alone
        # the two differ
        truth = resample_mask(view.object_mask, (256, 192))
        boundary_share = _band(truth, 1).sum() / 2 / truth.sum()
        assert iou(work, truth) > iou(ref, truth) - 0.5 * boundary_share, view.camera


def test_resample_mask_keeps_the_shape_and_refuses_another_view():
    yy, xx = np.mgrid[:384, :512]
    disc = (xx - 300.0) ** 2 + (yy - 200.0) ** 2 < 80.0 ** 2
    small = resample_mask(disc, (128, 96))
    y, x = np.mgrid[:96, :128]
    # the disc at the working size, in the pixel-centre convention of Camera.scaled: (u + 0.5) s − 0.5
    expect = (x - (300.5 / 4 - 0.5)) ** 2 + (y - (200.5 / 4 - 0.5)) ** 2 < 20.0 ** 2
    assert small.shape == (96, 128) and not ((small ^ expect) & ~_band(expect, 1)).any()
    back = resample_mask(small, (512, 384))
    assert back.shape == (384, 512) and iou(back, disc) > 0.97
    assert resample_mask(disc, (512, 384)) is disc
    with pytest.raises(ValueError, match="camera mismatch"):
        resample_mask(disc, (128, 128), where="cam_03/000000.png")


def test_working_scale_and_size_follow_camera_scaled():
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    rig = make_rig(SynthRigOptions(n_cameras=2), seed=0)
    sizes = [c.size_wh for c in rig]
    s = working_scale(sizes, 512)
    assert s == 512 / max(w for w, _ in sizes)
    assert [working_size(wh, s) for wh in sizes] == [c.size_wh for c in rig.scaled(s)]
    assert working_scale([(512, 384)], 512) == 1.0 and working_scale(sizes, None) == 1.0
    img = np.arange(16 * 8 * 3, dtype=np.uint8).reshape(8, 16, 3)
    assert working_image(img, 1.0) is img and working_image(img, 0.5).shape == (4, 8, 3)
