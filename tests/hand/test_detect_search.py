"""The search over crops, rotations and mirror images (hmdo_geom.hand.detect.search).

The image backend here is a stand-in, :class:`BlobHandBackend`: a "hand" is drawn as three discs (red palm,
green finger tips, blue thumb) and the stand-in answers only when the crop is right — the hand upright
(within 35°) and neither filling the crop nor tiny in it — the way MediaPipe's palm detector fails. Its 21
keypoints are a fixed template laid on the discs it finds, so the tests check the geometry of the crops and
of the mapping back, not any detector's luck.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from hmdo_geom.hand.detect.search import (
    SearchingBackend,
    SearchOptions,
    crop_from_image,
    detect_in_box,
    image_from_crop,
    search_hands,
)

_spec = importlib.util.spec_from_file_location("blob_hands", Path(__file__).with_name("blob_hands.py"))
blob_hands = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blob_hands)
BlobHandBackend, TEMPLATE, blank, draw_hand, hand_points = (
    blob_hands.BlobHandBackend, blob_hands.TEMPLATE, blob_hands.blank, blob_hands.draw_hand, blob_hands.hand_points)


def mean_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=1).mean())


@pytest.mark.parametrize("rotation", [0.0, 0.7, -2.0, math.pi])
@pytest.mark.parametrize("mirror", [False, True])
def test_crop_maps_invert_and_orient(rotation, mirror):
    box = (100.0, 50.0, 180.0, 170.0)  # 80 × 120 px, centre (140, 110)
    a, size = crop_from_image(box, rotation=rotation, mirror=mirror, pad=0.25, crop_px=512)
    assert size == 180  # 120 · 1.5
    back = image_from_crop(a)
    pts = np.random.default_rng(0).uniform(0, 300, (10, 2))
    crop = pts @ a[:, :2].T + a[:, 2]
    np.testing.assert_allclose(crop @ back[:, :2].T + back[:, 2], pts, atol=1e-9)
    centre = a[:, :2] @ [140.0, 110.0] + a[:, 2]
    np.testing.assert_allclose(centre, [(size - 1) / 2] * 2, atol=1e-9)
    # the crop's up (−v) is the image direction (sin θ, −cos θ); mirroring does not change up
    up_img = back[:, :2] @ [0.0, -1.0]
    np.testing.assert_allclose(up_img / np.linalg.norm(up_img), [math.sin(rotation), -math.cos(rotation)],
                               atol=1e-9)
    assert np.linalg.det(a[:, :2]) * (-1 if mirror else 1) > 0


def test_crop_validates_the_box():
    with pytest.raises(ValueError, match="box_xyxy"):
        crop_from_image((10, 10, 5, 20))


@pytest.mark.parametrize("direction", [math.radians(100), math.radians(-150), math.radians(20)])
def test_detect_in_box_maps_points_back_to_the_image(direction):
    img = blank(400, 300)
    truth = draw_hand(img, (210, 140), direction, 40)
    box = (150, 80, 270, 200)
    backend = BlobHandBackend()
    found = detect_in_box(backend, img, box, rotation=direction, pad=0.25)
    assert len(found) == 1 and found[0].hand == "right"
    assert mean_error(found[0].points, truth) < 1.5  # disc centroids of antialiased discs, 40 px hand
    if abs(direction) > math.radians(40):  # the stand-in refuses a crop that leaves the hand tilted
        assert detect_in_box(backend, img, box, rotation=0.0, pad=0.25) == []


@pytest.mark.parametrize("side", ["right", "left"])
def test_mirrored_crop_gives_the_side_back(side):
    img = blank(300, 300)
    truth = draw_hand(img, (150, 160), 0.3, 45, side)
    found = detect_in_box(BlobHandBackend(), img, (90, 90, 210, 210), rotation=0.3, mirror=True, pad=0.2)
    assert len(found) == 1 and found[0].hand == side
    assert mean_error(found[0].points, truth) < 1.5


def test_points_outside_the_image_get_no_confidence():
    img = blank(200, 200)
    draw_hand(img, (100, 185), 0.0, 50)  # the wrist keypoint (v = 210) lies below the image
    found = detect_in_box(BlobHandBackend(), img, (40, 110, 160, 230), pad=0.2)
    assert len(found) == 1
    out = found[0].points[:, 1] > 199.5
    assert out.any() and np.all(found[0].confidence[out] == 0) and np.all(found[0].confidence[~out] == 1)


@pytest.mark.parametrize("case", ["fills the image", "upside down", "turned 135°", "small in a wide image"])
def test_search_finds_what_the_plain_detection_misses(case):
    if case == "fills the image":
        img = blank(224, 224)
        truth = draw_hand(img, (112, 140), 0.1, 120)  # 0.54 of the image: too large for the stand-in
    elif case == "upside down":
        img = blank(320, 240)
        truth = draw_hand(img, (160, 110), math.pi, 60)
    elif case == "turned 135°":
        img = blank(320, 240)
        truth = draw_hand(img, (170, 120), math.radians(-135), 60)
    else:
        img = blank(1280, 720)
        truth = draw_hand(img, (1000, 500), 0.0, 50)  # 0.07 of the shorter side: too small
    backend = BlobHandBackend()
    assert backend.detect(img) == []
    found = search_hands(backend, img, SearchOptions())
    assert len(found) == 1 and found[0].hand == "right"
    assert mean_error(found[0].points, truth) < 0.05 * np.ptp(truth, axis=0).max()


def test_search_stops_after_a_good_plain_detection():
    img = blank(320, 240)
    draw_hand(img, (160, 130), 0.0, 60)
    backend = BlobHandBackend()
    assert len(search_hands(backend, img, SearchOptions())) == 1
    assert backend.calls == 1


def test_low_scores_search_on_merge_duplicates_and_respect_the_cap():
    img = blank(480, 240)
    t1 = draw_hand(img, (120, 130), 0.0, 60)
    t2 = draw_hand(img, (360, 110), math.radians(180), 50, "left")
    backend = BlobHandBackend(score=0.6)  # below min_score: every try is made
    found = search_hands(backend, img, SearchOptions(max_tries=50))
    assert backend.calls == 51
    assert len(found) == 2  # found many times each, merged to one per hand
    by_side = {d.hand: d for d in found}
    assert mean_error(by_side["right"].points, t1) < 3 and mean_error(by_side["left"].points, t2) < 3


def test_n_hands_keeps_searching_for_the_second_hand():
    img = blank(480, 240)
    draw_hand(img, (120, 130), 0.0, 60)
    draw_hand(img, (360, 110), math.radians(180), 50, "left")
    backend = BlobHandBackend()
    assert len(search_hands(backend, img, SearchOptions(n_hands=1))) == 1  # the upright one, plain
    assert backend.calls == 1
    found = search_hands(backend, img, SearchOptions(n_hands=2))
    assert sorted(d.hand for d in found) == ["left", "right"]


def test_searching_backend_wraps_and_records_the_search():
    inner = BlobHandBackend()
    with SearchingBackend(inner, SearchOptions(max_tries=8)) as b:
        assert b.name == inner.name
        assert b.config()["search"]["max_tries"] == 8
        img = blank(224, 224)
        draw_hand(img, (112, 112), math.pi / 2, 50)
        assert len(b.detect(img)) == 1


@pytest.mark.parametrize("kw", [{"pads": (-0.1,)}, {"scales": (0.0,)}, {"scales": (1.5,)}, {"rotations": ()},
                                {"min_score": 2.0}, {"n_hands": 0}, {"max_tries": -1}, {"merge_factor": 0.0}])
def test_search_options_reject_bad_values(kw):
    with pytest.raises(ValueError, match="SearchOptions"):
        SearchOptions(**kw)
