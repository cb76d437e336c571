"""Classical segmentation on a tiny rendered scene with known masks (shadows, sensor noise, a skin occluder)."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.segment.classical import (
    ClassicalOptions,
    clean_mask,
    foreground_mask,
    iou,
    normalized_ycrcb,
    segment_classical,
    skin_mask,
)


def test_foreground_ignores_cast_shadows(tiny_scene):
    # The doll and finger cast shadows on the table: foreground must match doll ∪ finger, not their shadows.
    for view, plate in zip(tiny_scene["views"], tiny_scene["plates"], strict=True):
        fg = clean_mask(foreground_mask(view.color, plate))
        truth = view.instance > 0
        assert iou(fg, truth) > 0.9, view.camera
        # Shadow pixels: the table darkened by the key-light shadow (ratio ~0.37), not foreground.
        ratio = view.color.astype(float).sum(2) / np.maximum(plate.astype(float).sum(2), 1)
        shadow = (~truth) & (ratio < 0.6)
        assert shadow.sum() > 50, "the scene should contain a cast shadow"
        assert fg[shadow].mean() < 0.05


def test_classical_object_mask_and_hand_removed(tiny_scene):
    opts = ClassicalOptions(object_colors=tiny_scene["doll"].vertex_colors)
    for view, plate in zip(tiny_scene["views"], tiny_scene["plates"], strict=True):
        mask = segment_classical(view.color, plate, opts)
        # 256×192 views, object ~2000 px: a 1-px boundary band is ~10 % of it; 0.85 leaves room for that.
        assert iou(mask, view.object_mask) > 0.85, view.camera
        hand = view.hand_mask
        assert hand.sum() > 30, "the finger should be visible"
        assert mask[hand].mean() < 0.1, "the hand must be cut out of the object mask"


def test_without_hand_removal_the_hand_stays(tiny_scene):
    view, plate = tiny_scene["views"][0], tiny_scene["plates"][0]
    kept = segment_classical(view.color, plate, ClassicalOptions(remove_hand=False))
    assert kept[view.hand_mask].mean() > 0.5


def test_grabcut_option_refines_without_loss(tiny_scene):
    base = ClassicalOptions(object_colors=tiny_scene["doll"].vertex_colors)
    gc = ClassicalOptions(object_colors=tiny_scene["doll"].vertex_colors, grabcut=True)
    for view, plate in zip(tiny_scene["views"], tiny_scene["plates"], strict=True):
        a = iou(segment_classical(view.color, plate, base), view.object_mask)
        b = iou(segment_classical(view.color, plate, gc), view.object_mask)
        assert b > 0.85 and b > a - 0.03, (view.camera, a, b)


def test_skin_box_is_shading_invariant():
    skin = np.array([224, 172, 150], float)
    orange = np.array([236, 138, 38], float)
    img = np.stack([np.stack([c * s for s in (1.0, 0.6, 0.35)]) for c in (skin, orange)]).astype(np.uint8)
    y, cr, cb = normalized_ycrcb(img)
    assert np.ptp(cr[0]) < 3 and np.ptp(cb[0]) < 3  # rescaled chroma barely moves with shading
    m = skin_mask(np.repeat(np.repeat(img, 8, axis=0), 8, axis=1))
    assert m[:7].all() and not m[9:].any()  # every shade of skin is skin, no shade of orange is


def test_template_colours_keep_skin_like_object():
    pink = np.full((16, 16, 3), (246, 176, 182), np.uint8)  # a pig-pink doll: inside the generic skin box
    assert skin_mask(pink).all()
    opts = ClassicalOptions(object_colors=np.array([[246, 176, 182], [30, 30, 30]], np.uint8))
    assert not skin_mask(pink, opts).any()


def test_empty_scene_gives_empty_mask(tiny_scene):
    plate = tiny_scene["plates"][0]
    rng = np.random.default_rng(0)
    noisy = np.clip(plate + rng.normal(0, 2, plate.shape), 0, 255).astype(np.uint8)
    assert not segment_classical(noisy, plate).any()


def test_bad_input_names_the_argument():
    img = np.zeros((10, 12, 3), np.uint8)
    with pytest.raises(ValueError, match="background"):
        segment_classical(img, np.zeros((10, 11, 3), np.uint8))
    with pytest.raises(ValueError, match="image"):
        segment_classical(img[..., 0], img)
    with pytest.raises(ValueError, match="shadow_ratio_min"):
        ClassicalOptions(shadow_ratio_min=1.5)


def test_rare_template_colours_do_not_count():
    # A colour held by a real region of the template (>= 0.2 % of its vertices) keeps skin-like pixels in the
    # object; a handful of vertices with it (region-border blends) does not.
    pink = np.full((16, 16, 3), (246, 176, 182), np.uint8)
    orange = np.tile(np.array([[236, 138, 38]], np.uint8), (2000, 1))
    few = np.concatenate([orange, np.tile(np.array([[246, 176, 182]], np.uint8), (2, 1))])
    many = np.concatenate([orange, np.tile(np.array([[246, 176, 182]], np.uint8), (40, 1))])
    assert skin_mask(pink, ClassicalOptions(object_colors=few)).all()
    assert not skin_mask(pink, ClassicalOptions(object_colors=many)).any()


def test_skin_rim_grows_over_blends_but_not_object_colours():
    img = np.zeros((20, 30, 3), np.uint8)
    img[:, :10] = (224, 172, 150)  # skin
    img[:, 10] = (200, 120, 90)  # a blended hand-edge column: outside the skin box's chroma? either way
    img[:, 11:] = (236, 138, 38)  # orange object
    colors = np.tile(np.array([[236, 138, 38]], np.uint8), (100, 1))
    base = skin_mask(img, ClassicalOptions(object_colors=colors))
    grown = skin_mask(img, ClassicalOptions(object_colors=colors, skin_dilate=2))
    assert base[:, :9].all() and not base[:, 12:].any()
    assert grown[:, :11].all()  # the rim over the blend joins the hand ...
    assert not grown[:, 12:].any()  # ... but not the object's own colour


def test_compiled_plate_test_equals_the_numpy_path(tiny_scene):
    # the numba kernel makes the same float32 operations in the same order: the same mask bit for bit
    from hmdo_geom.segment.plate_numba import plate_kernel

    assert plate_kernel() is not None  # numba is a core dependency (pyproject.toml)
    rng = np.random.default_rng(3)
    for view, plate in zip(tiny_scene["views"], tiny_scene["plates"], strict=True):
        noisy = np.clip(view.color.astype(int) + rng.integers(-6, 7, view.color.shape), 0, 255).astype(np.uint8)
        for o in (ClassicalOptions(), ClassicalOptions(blur_sigma=0.0, distortion_frac=0.05, highlight_ratio_max=1.3)):
            for img in (view.color, noisy):
                a = foreground_mask(img, plate, o, backend="numpy")
                np.testing.assert_array_equal(foreground_mask(img, plate, o), a)
    with pytest.raises(ValueError, match="backend"):
        foreground_mask(view.color, plate, backend="gpu")


def test_cropped_component_steps_equal_whole_image_labelling():
    # holes and components are labelled on the mask's bounding box only: the same masks as labelling it whole
    import cv2

    from hmdo_geom.segment.classical import _fill_small_holes, drop_small_components

    def fill_ref(mask, max_area):
        n, lab, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
        h, w = mask.shape
        x, y, bw, bh, area = (stats[:, i] for i in range(5))
        fill = (area <= max_area) & ~((x == 0) | (y == 0) | (x + bw == w) | (y + bh == h))
        fill[0] = False
        return mask | fill[lab]

    def drop_ref(mask, min_frac, min_px):
        n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        area = stats[:, cv2.CC_STAT_AREA].copy()
        area[0] = 0
        return ((area >= max(min_px, min_frac * area.max())) & (np.arange(n) > 0))[lab]

    rng = np.random.default_rng(0)
    for trial in range(40):
        h, w = 48, 64
        m = np.zeros((h, w), bool)
        y0, x0 = rng.integers(0, h - 8), rng.integers(0, w - 8)
        y1, x1 = rng.integers(y0 + 2, h + 1), rng.integers(x0 + 2, w + 1)  # boxes reaching the border too
        m[y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0)) < rng.uniform(0.3, 0.9)
        if trial % 5 == 0:
            m[:] = False
        for area in (0, 3, 20):
            np.testing.assert_array_equal(_fill_small_holes(m, area), fill_ref(m, area))
        for frac, px in ((0.0, 1), (0.2, 3), (0.5, 10)):
            np.testing.assert_array_equal(drop_small_components(m, frac, px), drop_ref(m, frac, px) if m.any() else m)


def test_nearest_reference_distances_equal_a_kd_tree():
    from scipy.spatial import cKDTree

    from hmdo_geom.segment.classical import _nearest

    rng = np.random.default_rng(1)
    refs = rng.random((26, 2)).astype(np.float32)
    pts = rng.random((5000, 2)).astype(np.float32)
    np.testing.assert_array_equal(_nearest(pts, refs, block=777), cKDTree(refs).query(pts, k=1)[0].astype(np.float32))
    assert _nearest(np.zeros((0, 2), np.float32), refs).shape == (0,)
