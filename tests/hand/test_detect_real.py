"""Real labelled hands (../shared/data/hands): keypoint-order mapping, and MediaPipe against the labels."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hmdo_geom.hand.detect.file_backend import (
    DATASET_ORDERS,
    KeypointOrder,
    order_from_names,
    read_coco_hand_labels,
    to_project_order,
)
from hmdo_geom.hand.detect.mediapipe_backend import mediapipe_available

MCP_TIP = ((5, 8), (9, 12), (13, 16), (17, 20))


def _rhd(shared_data):
    path = shared_data / "hands" / "rhd" / "test_rhd.json"
    doc = json.loads(path.read_text())
    return path, doc


def test_rhd_order_mapping_gives_anatomical_bones(shared_data):
    """RHD lists each finger tip first: mapped, every finger's proximal phalanx (MCP→PIP) is longer than its
    distal one (DIP→tip) in 3D, a pose-independent fact that the unmapped order reverses."""
    _, doc = _rhd(shared_data)
    assert DATASET_ORDERS["rhd"] is KeypointOrder.RHD
    for ann in doc["annotations"]:
        J = np.array(ann["joint_cam"])  # millimetres, camera frame
        for order, longer in ((KeypointOrder.RHD, True), (KeypointOrder.PROJECT, False)):
            P = to_project_order(J, order)
            for m, _ in MCP_TIP:
                proximal = np.linalg.norm(P[m + 1] - P[m])
                distal = np.linalg.norm(P[m + 3] - P[m + 2])
                assert bool(proximal > distal) == longer, (ann["id"], order, m)
        P = to_project_order(J, KeypointOrder.RHD)
        assert 60 < np.linalg.norm(P[9] - P[0]) < 120  # wrist to middle MCP, mm


def test_rhd_chirality_matches_hand_type(shared_data):
    """Thumb on the correct side: with n = (index MCP − little MCP) × (middle MCP − wrist), a right hand's
    fingers flex towards +n (its palm side) and a left hand's towards −n."""
    _, doc = _rhd(shared_data)
    sides = set()
    for ann in doc["annotations"]:
        P = to_project_order(np.array(ann["joint_cam"]), KeypointOrder.RHD)
        n = np.cross(P[5] - P[17], P[9] - P[0])
        n /= np.linalg.norm(n)
        flex = np.mean([(P[t] - P[m]) @ n for m, t in MCP_TIP])
        assert (flex > 5.0) if ann["hand_type"] == "right" else (flex < -5.0), (ann["id"], flex)
        sides.add(ann["hand_type"])
    assert sides == {"left", "right"}


def test_rhd_labels_2d_match_the_projected_3d_joints(shared_data):
    path, doc = _rhd(shared_data)
    labels = read_coco_hand_labels(path)
    images = {im["id"]: im for im in doc["images"]}
    for lab, ann in zip(labels, doc["annotations"], strict=True):
        J = to_project_order(np.array(ann["joint_cam"]), KeypointOrder.RHD)
        cp = images[ann["image_id"]]["cam_param"]
        uv = J[:, :2] / J[:, 2:] * np.array(cp["focal"]) + np.array(cp["princpt"])
        np.testing.assert_allclose(lab.points, uv, atol=0.5)
        assert lab.hand == ann["hand_type"]


@pytest.mark.parametrize("dataset", ["freihand", "panoptic"])
def test_project_order_datasets_wrist_far_from_tips(shared_data, dataset):
    """FreiHAND and Panoptic use the project order: on average the fingertips lie farther from the wrist
    than the knuckles (MCPs) do, and each finger's chain is contiguous (no bone longer than the hand box)."""
    labels = read_coco_hand_labels(shared_data / "hands" / dataset / f"test_{dataset}.json")
    assert DATASET_ORDERS[dataset] is KeypointOrder.PROJECT and labels
    tips, mcps = [], []
    for lab in labels:
        p, s = lab.points, lab.box_size
        tips.append(np.mean([np.linalg.norm(p[t] - p[0]) for _, t in MCP_TIP]) / s)
        mcps.append(np.mean([np.linalg.norm(p[m] - p[0]) for m, _ in MCP_TIP]) / s)
        for m, t in MCP_TIP:
            assert np.all(np.linalg.norm(np.diff(p[[0, m, m + 1, m + 2, t]], axis=0), axis=1) < s)
    assert np.mean(tips) > np.mean(mcps) * 1.15


def test_category_names_of_project_order_files_map_to_identity(shared_data):
    doc = json.loads((shared_data / "hands" / "freihand" / "test_freihand.json").read_text())
    np.testing.assert_array_equal(order_from_names(doc["categories"][0]["keypoints"]), np.arange(21))


@pytest.mark.skipif(not mediapipe_available(), reason="mediapipe is not installed (make detect)")
def test_mediapipe_on_real_hands_meets_a_measured_floor(shared_data):
    """Measured (mediapipe 0.10.14, model_complexity 1): 12/15 hands detected, every side right, PCK@0.2 of
    the box 83% over detected hands (RHD 100%), mean error 0.12 of the box. Floors leave room for other
    CPUs' numerics: 10/15 detected, PCK ≥ 70%, RHD ≥ 90%, sides ≥ 90% right, error < 0.2 box."""
    import importlib.util
    from pathlib import Path

    # load the benchmark script by path: putting benchmarks/ on sys.path would shadow the calibration package
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "hand_detect_real.py"
    spec = importlib.util.spec_from_file_location("_hand_detect_real", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    res = bench.measure_real_detector(shared_data)
    o = res["overall"]
    assert o["n_hands"] == 15
    assert o["n_detected"] >= 10
    assert o["pck"] >= 0.70
    assert o["mean_rel_error"] < 0.2
    assert res["datasets"]["rhd"]["pck"] >= 0.9
    assert o["n_sided"] >= 8 and o["handedness_accuracy"] >= 0.9  # the mirrored-selfie label swap is right


@pytest.mark.skipif(not mediapipe_available(), reason="mediapipe is not installed (make detect)")
def test_search_finds_the_hands_plain_mediapipe_misses(shared_data):
    """Measured (mediapipe 0.10.14, ``SearchOptions()`` defaults): 15/15 hands detected (plain: 12/15), every side
    right, PCK@0.2 85.1% counting misses (plain: 66.3%). Floors leave room for other CPUs' numerics: 14/15
    detected, PCK@0.2 counting misses ≥ 80% and above plain's, sides ≥ 90% right."""
    import importlib.util
    from pathlib import Path

    from hmdo_geom.hand.detect.search import SearchOptions

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "hand_detect_real.py"
    spec = importlib.util.spec_from_file_location("_hand_detect_real", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    plain = bench.measure_real_detector(shared_data)["overall"]
    res = bench.measure_real_detector(shared_data, search=SearchOptions())
    o = res["overall"]
    assert res["backend"]["search"]["max_tries"] == SearchOptions().max_tries
    assert o["n_detected"] >= 14 and o["n_detected"] >= plain["n_detected"]
    assert o["pck_all"] >= 0.80 and o["pck_all"] > plain["pck_all"] + 0.1
    assert o["handedness_accuracy"] >= 0.9
