"""Training composites: shapes, determinism, and masks that match what was drawn."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.segment.composites import CompositeGenerator, CompositeOptions

from .conftest import finger, two_sphere_doll

PLAIN = dict(shadow_prob=0.0, noise_sigma=(0.0, 0.0), blur_prob=0.0, color_jitter=0.0)


def _orange_doll() -> TriMesh:
    d = two_sphere_doll()
    return TriMesh(vertices=d.vertices, faces=d.faces,
                   vertex_colors=np.tile(np.array([255, 120, 0], np.uint8), (len(d.vertices), 1)))


def _blue(h=60, w=80):
    return np.tile(np.array([0, 0, 255], np.uint8), (h, w, 1))


def test_shapes_and_determinism():
    gen = CompositeGenerator(two_sphere_doll(), [_blue()], hand_meshes=[finger()],
                             options=CompositeOptions(size_wh=(48, 32)))
    a = gen.sample(np.random.default_rng(7))
    b = gen.sample(np.random.default_rng(7))
    assert a.image.shape == (32, 48, 3) and a.image.dtype == np.uint8
    assert a.mask.shape == (32, 48) and a.mask.dtype == bool and a.hand.shape == (32, 48)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.mask, b.mask)
    images, masks = gen.batch(3, np.random.default_rng(0))
    assert images.shape == (3, 32, 48, 3) and masks.shape == (3, 32, 48)


def test_masks_match_what_was_drawn():
    # Orange object, blue background, skin hand, no augmentation: each pixel is exactly one of the three
    # (pixel-centre ray casting, no anti-aliasing), so the masks can be read back from the colours.
    gen = CompositeGenerator(_orange_doll(), [_blue()], hand_meshes=[finger()],
                             options=CompositeOptions(size_wh=(64, 48), hand_prob=1.0, flip_prob=0.5, **PLAIN))
    rng = np.random.default_rng(1)
    occluded = 0
    for _ in range(8):
        c = gen.sample(rng)
        img = c.image.astype(int)
        background = (img[..., 2] > img[..., 0]) & (img[..., 1] < 40)
        orange = (img[..., 0] > 0) & (img[..., 2] <= 2) & ~background
        assert c.mask.sum() > 20
        assert not (c.mask & c.hand).any()
        np.testing.assert_array_equal(c.mask, orange)
        np.testing.assert_array_equal(c.hand, ~orange & ~background)
        occluded += int(c.hand.any())
    assert occluded >= 4  # the finger touches the object, so it is seen in most samples


def test_hand_crops_cut_the_mask():
    crop = np.zeros((20, 20, 4), np.uint8)
    crop[..., 1] = 255  # pure green
    crop[..., 3] = 255
    gen = CompositeGenerator(_orange_doll(), [_blue()], hand_crops=[crop],
                             options=CompositeOptions(size_wh=(64, 48), hand_prob=0.0, crop_prob=1.0, **PLAIN))
    rng = np.random.default_rng(2)
    cut = 0
    for _ in range(6):
        c = gen.sample(rng)
        green = c.image[..., 1].astype(int) > 200
        assert not (c.mask & green).any()
        np.testing.assert_array_equal(c.hand, green)
        cut += int(green.any())
    assert cut >= 4


def test_bad_backgrounds_rejected():
    with pytest.raises(ValueError, match="backgrounds"):
        CompositeGenerator(two_sphere_doll(), [])
    with pytest.raises(ValueError, match=r"backgrounds\[0\]"):
        CompositeGenerator(two_sphere_doll(), [np.zeros((4, 4), np.uint8)])
