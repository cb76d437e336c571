"""Keypoint definitions: the map from the model's keypoints to a detector's (file, Jacobian, fit, choice)."""

import json

import numpy as np
import pytest

import hmdo_geom.hand.fit as fit_module
from hmdo_geom.hand.fit import FitOptions, fit_hand, keypoint_jacobian
from hmdo_geom.hand.keypoint_definition import (
    DEFINITIONS,
    KeypointDefinition,
    definition_for_detector,
    definition_path,
    detector_keypoints,
    load_definition,
    offsets_from_pose,
    palm_length,
    read_keypoint_definition,
    rest_offsets,
    write_keypoint_definition,
)
from hmdo_geom.hand.kp2d import Keypoints2D, read_kp2d, write_kp2d
from hmdo_geom.hand.track import TrackOptions, resolve_keypoint_definition
from hmdo_geom.synth.rig import SynthRigOptions, make_rig

WORKSPACE = np.array([0.0, 0.0, 0.12])


@pytest.fixture(scope="module")
def cameras():
    return list(make_rig(SynthRigOptions(n_cameras=6), seed=0))


def _definition(seed=0, scale=0.08):
    """A stand-in definition: random offsets of about ``scale`` palm lengths (~7 mm), the wrist's larger."""
    rng = np.random.default_rng(seed)
    off = rng.normal(0.0, scale / np.sqrt(3), (21, 3))
    off[0] *= 1.6
    return KeypointDefinition(name="mediapipe", offsets=off, spread=np.full((21, 3), 0.01),
                              provenance={"test": "random offsets"})


def _pose(model, seed, spread=0.7):
    rng = np.random.default_rng(seed)
    th = model.sample_pose(rng, spread=spread)
    th[3:6] = WORKSPACE - model.joints[0] + rng.normal(0, 0.02, 3)
    return th


def test_round_trip(tmp_path):
    d = _definition()
    p = write_keypoint_definition(tmp_path / "def.json", d)
    back = read_keypoint_definition(p)
    assert back.name == d.name and back.provenance == d.provenance
    np.testing.assert_allclose(back.offsets, d.offsets, atol=1e-6)  # written to 6 decimals
    np.testing.assert_allclose(back.spread, d.spread, atol=1e-6)


@pytest.mark.parametrize("edit, field", [
    (lambda doc: doc.update(kind="something else"), "kind"),
    (lambda doc: doc.update(schema_version=99), "schema_version"),
    (lambda doc: doc.update(offsets=[[0.0, 0.0, 0.0]] * 20), "offsets"),
    (lambda doc: doc.update(offsets=[[0.0, None, 0.0]] * 21), "offsets"),
    (lambda doc: doc.update(spread="wide"), "spread"),
    (lambda doc: doc.update(name=""), "name"),
])
def test_bad_file_one_clear_line(tmp_path, edit, field):
    p = write_keypoint_definition(tmp_path / "def.json", _definition())
    doc = json.loads(p.read_text())
    edit(doc)
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError) as err:
        read_keypoint_definition(p)
    msg = str(err.value)
    assert str(p) in msg and f"{field}:" in msg and "\n" not in msg


def test_packaged_definitions_load():
    assert load_definition("model") is None
    for name in DEFINITIONS[1:]:
        assert definition_path(name).is_file()
        d = load_definition(name)
        assert d.name == name and d.provenance  # it says how it was fitted
    with pytest.raises(ValueError, match="keypoint_definition"):
        load_definition("openpose")
    with pytest.raises(ValueError, match="keypoint_definition"):
        FitOptions(keypoint_definition="openpose")


def test_offsets_invert_and_mirror(right_hand):
    """offsets_from_pose inverts detector_keypoints; a left hand's detector keypoints mirror the right's."""
    d = _definition(1)
    th = _pose(right_hand, 3)
    for model in (right_hand, right_hand.mirrored()):
        rest = model.shaped_rest(None)[0]
        fk = model.forward(th)
        det = detector_keypoints(fk.keypoints, fk.rotations, rest_offsets(d, model.side, rest), model.parents)
        back = offsets_from_pose(det, fk.keypoints, fk.rotations, model.parents, palm_length(rest), model.side)
        np.testing.assert_allclose(back, d.offsets, atol=1e-12)
    # scale: a 20 % larger hand gets 20 % larger offsets (in metres)
    shape = np.r_[1.2, np.ones(15)]
    off1 = rest_offsets(d, "right", right_hand.shaped_rest(None)[0])
    off2 = rest_offsets(d, "right", right_hand.shaped_rest(shape)[0])
    np.testing.assert_allclose(off2, 1.2 * off1, rtol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_jacobian_matches_finite_differences_with_the_map(right_hand, side):
    model = right_hand if side == "right" else right_hand.mirrored()
    rng = np.random.default_rng(7)
    th = model.sample_pose(rng)
    shape = np.r_[1.1, rng.uniform(0.9, 1.1, 15)]
    off = rest_offsets(_definition(2), side, model.shaped_rest(shape)[0])
    X, J = keypoint_jacobian(model, th, shape, off)
    X0 = model.keypoints(th, shape=shape)
    assert np.min(np.linalg.norm(X - X0, axis=1)) > 1e-4  # the map moves every keypoint
    e = 1e-6
    Jn = np.empty_like(J)
    for i in range(len(th)):
        a, b = th.copy(), th.copy()
        a[i] += e
        b[i] -= e
        Jn[:, :, i] = (keypoint_jacobian(model, a, shape, off)[0]
                       - keypoint_jacobian(model, b, shape, off)[0]) / (2 * e)
    # central differences of smooth FK: truncation ~ e² and rounding ~ 1e-16 / e, both far below 1e-7
    np.testing.assert_allclose(J, Jn, atol=1e-7)


def test_fit_with_the_map_recovers_the_joints(right_hand, cameras, monkeypatch):
    """Detections made with a known definition (σ = 2 px, 6 views): the fit with that definition finds the
    joints to the noise level, the fit without it is off by about the definition's offsets.

    Noise floor: 2 px at f ≈ 2319 px and ~0.75 m is 0.65 mm per view and axis, ~0.3 mm over 6 views; the
    definition's offsets average ~7 mm (wrist ~11 mm), so the model-definition fit cannot get below ~2 mm.
    """
    d = _definition(4)
    monkeypatch.setattr(fit_module, "load_definition", lambda name: d if name == "mediapipe" else None)
    rng = np.random.default_rng(11)
    errs = {"model": [], "mediapipe": []}
    for seed in range(4):
        th = _pose(right_hand, 20 + seed)
        fk = right_hand.forward(th)
        off = rest_offsets(d, "right", right_hand.shaped_rest(None)[0])
        det = detector_keypoints(fk.keypoints, fk.rotations, off, right_hand.parents)
        uv = np.stack([c.project(det)[0] for c in cameras]) + rng.normal(0, 2.0, (len(cameras), 21, 2))
        conf = np.full((len(cameras), 21), 0.9)
        kp3d = det + rng.normal(0, 0.001, det.shape)  # stand-in for the triangulated detector keypoints
        for name in errs:
            fit = fit_hand(right_hand, cameras, uv, conf, kp3d, options=FitOptions(keypoint_definition=name))
            errs[name].append(np.mean(np.linalg.norm(fit.joints - fk.joints, axis=1)))
            if name == "mediapipe":
                np.testing.assert_allclose(fit.detector_keypoints, detector_keypoints(
                    fit.keypoints, right_hand.forward(fit.theta).rotations, off, right_hand.parents))
    on, off_ = np.mean(errs["mediapipe"]), np.mean(errs["model"])
    assert on < 1.0e-3, errs
    assert on < 0.3 * off_, errs


def test_definition_chosen_from_the_detector(tmp_path):
    assert definition_for_detector("mediapipe") == "mediapipe"
    assert definition_for_detector("simulated", "simulated (honest)") == "mediapipe"
    assert definition_for_detector("simulated", "simulated (oracle)") == "model"
    assert definition_for_detector("simulated") == "model"
    assert definition_for_detector("file") == "model"
    kp = Keypoints2D(frames=np.arange(1), cameras=("a", "b"), hands=("right",), points=np.zeros((1, 2, 1, 21, 2)),
                     confidence=np.ones((1, 2, 1, 21)), backend="simulated", model="simulated (honest)")
    back = read_kp2d(write_kp2d(tmp_path / "kp2d.json", kp))
    assert back.model == "simulated (honest)"
    assert back.for_cameras(["b", "a"]).model == "simulated (honest)"
    assert resolve_keypoint_definition(TrackOptions(), back).fit.keypoint_definition == "mediapipe"
    assert resolve_keypoint_definition(TrackOptions(keypoint_definition="model"), back).fit.keypoint_definition == \
        "model"
    with pytest.raises(ValueError, match="keypoint_definition"):
        TrackOptions(keypoint_definition="openpose")


def test_honest_simulator_centres_on_the_definition(right_hand, cameras):
    """The honest simulated detector (a stand-in for MediaPipe) given the true pose's MediaPipe keypoints:
    its median 2D error about their projection is the measured residual ``definition_bias_rel``, not the
    whole 2D bias. 400 draws of one view: the median's standard error is ~1.25 σ / √400 ≈ 0.06 σ, and
    the tail (8 %) shifts it by well under 0.1 σ; the bound is 0.25 of each joint's spread."""
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions, definition_keypoints, detect, hand_axes

    o = SimulatedDetectorOptions(temporal_rho=0.0, miss_rate=0.0, hand_log_spread=0.0)
    th = _pose(right_hand, 5, spread=0.3)
    X = right_hand.keypoints(th)
    D = definition_keypoints(right_hand, th, o)
    assert D is not None and np.linalg.norm(D[0] - X[0]) > 0.005  # MediaPipe's wrist is ~1.8 cm away
    cam = cameras[0]
    uv = cam.project(X)[0]
    box = float(np.max(np.ptp(uv, axis=0)))
    rng = np.random.default_rng(3)
    errs = [(detect(cam, X, [], rng, o, detector_keypoints=D).points - cam.project(D)[0]) @ hand_axes(uv).T / box
            for _ in range(400)]
    med = np.median(np.stack(errs), axis=0)
    tol = 0.25 * np.asarray(o.definition_spread_rel)[:, None]
    assert np.all(np.abs(med - np.asarray(o.definition_bias_rel)) < tol)
    assert definition_keypoints(right_hand, th, SimulatedDetectorOptions(oracle=True)) is None
