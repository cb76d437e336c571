"""Tracking crops, multi-view bootstrapping, sides and confidences from 3D (hmdo_geom.hand.detect.multiview).

The image backend is the stand-in of ``blob_hands.py`` (:class:`BlobHandBackend`: three discs per
"hand", answered only in an upright crop of the right size; its side is the image chirality, so a camera
behind the hand's plane labels it the other side). The scene: a blob hand in 3D and a calibrated ring of
cameras (one rolled 90° so the hand lies sideways in it, one behind the hand, one looking away). Truth is
the projection of the 3D blob hand's template; nothing of it reaches the code under test but the images.
"""

from __future__ import annotations

import importlib.util
import logging
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from hmdo_geom.camera import Camera
from hmdo_geom.hand.detect.multiview import (
    MultiviewOptions,
    chirality,
    detect_frame_multiview,
    detect_session_multiview,
)
from hmdo_geom.hand.detect.search import SearchOptions
from hmdo_geom.rig import Rig

_spec = importlib.util.spec_from_file_location("blob_hands", Path(__file__).with_name("blob_hands.py"))
blob_hands = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blob_hands)
BlobHandBackend, TEMPLATE, COLOURS = blob_hands.BlobHandBackend, blob_hands.TEMPLATE, blob_hands.COLOURS

W, H, F = 320, 240, 300.0
L = 0.08  # palm → tips, metres
#: views: azimuth (deg) of the camera on a 0.6 m ring, roll (deg), looking at the hand (False: away)
VIEWS = [(45, 0, True), (70, 0, True), (90, 0, True), (110, 0, True), (135, 0, True), (-90, 0, True),
         (80, 90, True), (60, 0, False)]
ROLLED, BEHIND, AWAY = 6, 5, 7
#: only the plain detection per view: what the tests show comes from the crops of tracking and bootstrapping
PLAIN = SearchOptions(max_tries=0)


def look_at(name: str, azimuth_deg: float, roll_deg: float = 0.0, towards: bool = True) -> Camera:
    a = math.radians(azimuth_deg)
    c = 0.6 * np.array([math.cos(a), math.sin(a), 0.0])
    z = -c / np.linalg.norm(c) if towards else c / np.linalg.norm(c)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = math.radians(roll_deg)
    x, y = math.cos(r) * x + math.sin(r) * y, -math.sin(r) * x + math.cos(r) * y
    R = np.stack([x, y, z])
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    return Camera(name=name, size_wh=(W, H), K=K, R=R, t=-R @ c)


def ring() -> Rig:
    return Rig(cameras=tuple(look_at(f"c{i}", *v) for i, v in enumerate(VIEWS)), name="test ring")


def blob_hand(palm, side: str = "right") -> dict:
    """3D discs of a hand pointing up (+z), its thumb towards −x (right: the front cameras, y > 0, see the
    stand-in's right-hand chirality) or +x (left)."""
    p = np.asarray(palm, float)
    t = np.array([-1.0, 0, 0]) if side == "right" else np.array([1.0, 0, 0])
    return {"palm": p, "tips": p + L * np.array([0, 0, 1.0]), "thumb": p + 0.6 * L * t}


def keypoints_3d(hand: dict) -> np.ndarray:
    p = hand["palm"]
    return p + TEMPLATE[:, :1] * (hand["tips"] - p) + TEMPLATE[:, 1:] / 0.6 * (hand["thumb"] - p)


def render(rig: Rig, hands: list[dict]) -> list[np.ndarray]:
    images = []
    for cam in rig:
        img = np.full((H, W, 3), 128, np.uint8)
        for hand in hands:
            for name in ("palm", "tips", "thumb"):
                uv, z = cam.project(hand[name][None])
                if z[0] <= 0:
                    continue
                r = max(2, round(0.12 * L * F / z[0]))
                cv2.circle(img, (round(uv[0, 0]), round(uv[0, 1])), r, COLOURS[name], -1, lineType=cv2.LINE_AA)
        images.append(img)
    return images


def truth_2d(rig: Rig, hand: dict) -> list[np.ndarray]:
    return [cam.project(keypoints_3d(hand))[0] for cam in rig]


def err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=1).mean())


def test_the_scene_defeats_the_plain_detection_where_intended():
    rig, hand = ring(), blob_hand((0, 0, 0))
    images = render(rig, [hand])
    backend = BlobHandBackend()
    found = [backend.detect(im) for im in images]
    assert found[ROLLED] == [] and found[AWAY] == []
    assert [d.hand for d in found[BEHIND]] == ["left"]  # the mirror view of a right hand
    assert all([d.hand for d in found[v]] == ["right"] for v in range(5))


def test_bootstrapping_finds_the_rolled_view_from_the_triangulated_hand():
    rig, hand = ring(), blob_hand((0.01, -0.02, 0.0))
    images, truth = render(rig, [hand]), truth_2d(rig, hand)
    res = detect_frame_multiview(BlobHandBackend(), images, rig, MultiviewOptions(search=PLAIN))
    assert set(res.points_3d) == {"right"}
    assert np.nanmean(np.linalg.norm(res.points_3d["right"] - keypoints_3d(hand), axis=1)) < 0.004  # 4 mm
    assert "right" in res.views[ROLLED] and res.bootstrapped >= 1
    assert err(res.views[ROLLED]["right"].points, truth[ROLLED]) < 2.0  # pixels, a 40 px hand
    assert res.views[AWAY] == {}  # a view that never sees the hand: no detection, no error
    off = detect_frame_multiview(BlobHandBackend(), images, rig, MultiviewOptions(search=PLAIN, bootstrap=False))
    assert "right" not in off.views[ROLLED]


def test_sides_come_from_3d_consistency_not_the_per_image_label():
    rig = ring()
    right, left = blob_hand((-0.07, 0.0, 0.0)), blob_hand((0.08, 0.02, 0.03), "left")
    images = render(rig, [right, left])
    res = detect_frame_multiview(BlobHandBackend(), images, rig, MultiviewOptions(search=PLAIN))
    assert set(res.points_3d) == {"right", "left"}
    for side, hand in (("right", right), ("left", left)):
        truth = truth_2d(rig, hand)
        for v in (*range(5), BEHIND):
            assert err(res.views[v][side].points, truth[v]) < 2.0, (side, v)
    assert res.relabelled >= 2  # the behind camera's two labels, swapped back


def test_chirality_of_a_flexed_hand():
    hand = keypoints_3d(blob_hand((0, 0, 0)))
    flexed = hand.copy()
    flexed[[8, 12, 16, 20]] += [0, 0.03, 0]  # tips towards +y
    c = chirality(flexed)
    mirrored = flexed * [-1, 1, 1]  # the mirror image is the other hand
    assert abs(chirality(hand)) < 1e-9 and c != 0 and np.sign(chirality(mirrored)) == -np.sign(c)


def test_a_view_with_two_hands_of_one_side_keeps_the_3d_consistent_one():
    rig, hand = ring(), blob_hand((0, 0, 0))
    images, truth = render(rig, [hand]), truth_2d(rig, hand)
    blob_hands.draw_hand(images[2], (60, 70), 0.0, 40)  # a second upright "right hand", seen by view 2 only
    assert len(BlobHandBackend().detect(images[2])) == 2
    res = detect_frame_multiview(BlobHandBackend(), images, rig, MultiviewOptions(search=PLAIN))
    assert err(res.views[2]["right"].points, truth[2]) < 2.0
    assert set(res.views[2]) == {"right"}


def test_confidence_drops_where_a_view_disagrees_with_the_triangulation():
    rig, hand = ring(), blob_hand((0, 0, 0))
    images = render(rig, [hand])
    # view 1: its tips disc drawn 0.35 L to the side (a wrong finger direction in that view only)
    bad = {**hand, "tips": hand["tips"] + [0.35 * L, 0, 0]}
    images[1] = render(Rig(cameras=(rig[1],)), [bad])[0]
    res = detect_frame_multiview(BlobHandBackend(), images, rig, MultiviewOptions(search=PLAIN))
    tips = [8, 12, 16, 20]
    conf = {v: res.views[v]["right"].confidence for v in (0, 1, 2, 3, 4, BEHIND)}
    assert conf[1][tips].max() < 0.3
    assert min(conf[v][tips].min() for v in (0, 2, 3, 4, BEHIND)) > 0.8
    assert conf[1][2] > 0.8  # the thumb's MCP (template a = −0.1: barely moved by the tips) still agrees


def test_the_track_crop_finds_the_rolled_view_in_the_next_frame():
    rig = ring()
    first = blob_hand((0.0, 0.0, 0.0))
    res = detect_frame_multiview(BlobHandBackend(), render(rig, [first]), rig, MultiviewOptions(search=PLAIN))
    assert (ROLLED, "right") in res.track
    moved = blob_hand((0.01, 0.005, 0.01))
    images, truth = render(rig, [moved]), truth_2d(rig, moved)
    no_boot = MultiviewOptions(search=PLAIN, bootstrap=False)
    nxt = detect_frame_multiview(BlobHandBackend(), images, rig, no_boot, res.track)
    assert err(nxt.views[ROLLED]["right"].points, truth[ROLLED]) < 2.0
    untracked = detect_frame_multiview(BlobHandBackend(), images, rig, no_boot)
    assert "right" not in untracked.views[ROLLED]


def _write_session(root: Path, rig: Rig, frames: list[list[np.ndarray]]) -> None:
    for k, images in enumerate(frames):
        for cam, img in zip(rig, images, strict=True):
            path = root / "cams" / cam.name / f"{k:06d}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), img[:, :, ::-1])


def test_detect_session_multiview_on_disk(tmp_path, caplog):
    from hmdo_geom.dataset import read_session

    rig = ring()
    hands = [blob_hand((0.0, 0.0, 0.0)), blob_hand((0.005, 0.0, 0.01))]
    _write_session(tmp_path, rig, [render(rig, [h]) for h in hands])
    session = read_session(tmp_path)
    with caplog.at_level(logging.INFO, logger="hmdo_geom.hand.detect.multiview"):
        kp = detect_session_multiview(session, rig, MultiviewOptions(search=PLAIN), backend=BlobHandBackend())
    assert kp.hands == ("right",) and kp.points.shape == (2, len(rig), 1, 21, 2)
    assert kp.cameras == tuple(session.camera_names)
    away = kp.cameras.index(f"c{AWAY}")
    assert not np.isfinite(kp.points[:, away]).any() and np.all(kp.confidence[:, away] == 0)
    assert f"c{AWAY}" in caplog.text
    for fi, h in enumerate(hands):
        truth = truth_2d(rig, h)
        for vi, name in enumerate(kp.cameras):
            if name != f"c{AWAY}":
                assert err(kp.points[fi, vi, 0], truth[rig.names.index(name)]) < 2.0, (fi, name)
    with pytest.raises(ValueError, match="size_wh"):
        detect_session_multiview(session, rig.scaled(0.5), backend=BlobHandBackend())
    with pytest.raises(ValueError, match="lacks"):
        detect_session_multiview(session, rig.subset(["c0", "c1"]), backend=BlobHandBackend())


def test_multiview_options_reject_bad_values():
    with pytest.raises(ValueError, match="agree_factor"):
        MultiviewOptions(agree_factor=0)
    with pytest.raises(ValueError, match="single_view_factor"):
        MultiviewOptions(single_view_factor=1.5)


def test_cli_multiview_needs_a_rig_and_mediapipe(tmp_path, capsys):
    from hmdo_geom.cli import main

    rig = ring()
    _write_session(tmp_path / "s", rig, [render(rig, [blob_hand((0, 0, 0))])])
    out = tmp_path / "kp2d.json"
    assert main(["hand", "detect", str(tmp_path / "s"), "--backend", "mediapipe", "--multiview",
                 "--out", str(out)]) == 2
    assert "--rig" in capsys.readouterr().err
    assert main(["hand", "detect", str(tmp_path / "s"), "--backend", "mediapipe", "--rig",
                 str(tmp_path / "nope.json"), "--out", str(out)]) == 2
    assert not out.exists()


def test_the_search_runs_when_no_view_finds_the_hand_plain():
    rig = ring()
    down = blob_hand((0, 0, 0))
    down["tips"] = down["palm"] - [0, 0, L]  # pointing down: upside down in every view
    images, truth = render(rig, [down]), truth_2d(rig, down)
    assert not any(BlobHandBackend().detect(im) for im in images)
    assert detect_frame_multiview(BlobHandBackend(), images, rig, MultiviewOptions(search=PLAIN)).points_3d == {}
    res = detect_frame_multiview(BlobHandBackend(), images, rig, MultiviewOptions())
    assert len(res.points_3d) == 1
    side = next(iter(res.points_3d))
    assert err(res.views[2][side].points, truth[2]) < 2.0


def test_relabel_by_3d_undoes_a_swapped_view_and_drops_a_lone_one():
    from hmdo_geom.hand.detect.multiview import relabel_by_3d
    from hmdo_geom.hand.kp2d import Keypoints2D
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    rig = make_rig(SynthRigOptions(n_cameras=6, distortion=False), seed=0).scaled(0.25)
    model = HandModel.build("right")
    X = model.rest_keypoints + np.array([0.0, 0.0, 0.15])  # a right hand above the table, in every view
    cams = list(rig)
    pts = np.full((1, 6, 2, 21, 2), np.nan)
    conf = np.zeros((1, 6, 2, 21))
    for v, cam in enumerate(cams):
        pts[0, v, 0] = cam.project(X)[0]
        conf[0, v, 0] = 0.95
    pts[0, 2, 1], pts[0, 2, 0] = pts[0, 2, 0], np.nan  # view 2: the right hand labelled left
    conf[0, 2, 1], conf[0, 2, 0] = 0.95, 0.0
    pts[0, 4, 1], conf[0, 4, 1] = pts[0, 4, 0] + 60.0, 0.9  # view 4: a second "left" hand nowhere else
    kp = Keypoints2D(frames=[0], cameras=tuple(rig.names), hands=("right", "left"), points=pts, confidence=conf,
                     backend="simulated")
    out, changed = relabel_by_3d(kp, cams)
    assert out.hands == ("right",) and changed == 2
    np.testing.assert_array_equal(out.points[0, :, 0], np.concatenate([pts[0, :2, 0], pts[0, 2:3, 1], pts[0, 3:, 0]]))
    np.testing.assert_array_equal(out.confidence[0, :, 0], np.full((6, 21), 0.95))
