"""Triangulation (Eq. 1): exact points through distorted cameras, confidence gating, RANSAC, failures."""

import numpy as np
import pytest

from hmdo_geom.hand.triangulate import (
    TriangulationOptions,
    TriangulationStatus,
    pair_schedule,
    triangulate,
)
from hmdo_geom.synth.rig import SynthRigOptions, make_rig


@pytest.fixture(scope="module")
def rig():
    r = make_rig(SynthRigOptions(), seed=3)  # 10 cameras, 2048×1536, barrel distortion
    assert np.any(r[0].dist != 0)
    return r


def _scene(rig, n_frames=6, n_kp=21, seed=0):
    rng = np.random.default_rng(seed)
    X = np.array([0.02, -0.01, 0.16]) + rng.normal(size=(n_frames, n_kp, 3)) * 0.04
    uv, z = rig.project(X.reshape(-1, 3))  # (V, F*K, 2)
    assert np.all(z > 0)
    uv = uv.reshape(len(rig), n_frames, n_kp, 2).transpose(1, 0, 2, 3).copy()
    conf = np.full(uv.shape[:3], 0.9)
    return X, uv, conf


def _backends():
    try:
        import numba  # noqa: F401
    except ImportError:
        return ["numpy"]
    return ["numpy", "numba"]


@pytest.mark.parametrize("backend", _backends())
def test_exact_points_through_distorted_cameras(rig, backend):
    X, uv, conf = _scene(rig)
    for ransac in (False, True):
        tri = triangulate(rig, uv, conf, TriangulationOptions(ransac=ransac, backend=backend))
        assert tri.points.shape == X.shape
        assert np.max(np.abs(tri.points - X)) < 1e-9
        assert np.all(tri.used) and np.all(tri.n_views == 10) and np.all(tri.ok)
        assert np.max(tri.reprojection_error_px) < 1e-6
        assert tri.used.shape == (6, 10, 21)
    # single-frame input gives F = 1
    one = triangulate(list(rig), uv[0], conf[0], TriangulationOptions(backend=backend))
    assert one.points.shape == (1, 21, 3)
    assert np.max(np.abs(one.points[0] - X[0])) < 1e-9


def test_low_confidence_views_ignored(rig):
    X, uv, conf = _scene(rig, n_frames=2)
    bad = uv.copy()
    bad[:, [2, 7]] += 80.0  # garbage in two views ...
    conf[:, [2, 7]] = 0.59  # ... that the detector flags below the 0.6 threshold
    tri = triangulate(rig, bad, conf, TriangulationOptions(ransac=False))
    assert np.max(np.abs(tri.points - X)) < 1e-9
    assert not tri.used[:, [2, 7]].any() and np.all(tri.n_views == 8) and np.all(tri.n_valid == 8)
    # with the threshold lowered they are used, and the (non-robust) DLT is pulled off
    low = triangulate(rig, bad, conf, TriangulationOptions(ransac=False, min_confidence=0.5))
    assert np.all(low.n_views == 10)
    assert np.median(np.linalg.norm(low.points - X, axis=-1)) > 1e-3


def test_confidence_weighting(rig):
    X, uv, conf = _scene(rig, n_frames=4, seed=9)
    bad = uv.copy()
    bad[:, 0] += 6.0  # one view off by 6 px, flagged by a low (but usable) confidence
    conf[:, 0] = 0.61
    conf[:, 1:] = 1.0
    w = triangulate(rig, bad, conf, TriangulationOptions(ransac=False))
    u = triangulate(rig, bad, conf, TriangulationOptions(ransac=False, weighted=False))
    e_w = np.linalg.norm(w.points - X, axis=-1)
    e_u = np.linalg.norm(u.points - X, axis=-1)
    assert np.all(e_w < e_u) and np.all(w.n_views == 10)
    # the error scales with the view's weight (a linear estimator): about 0.61² / 1² of the unweighted pull
    assert 0.25 < np.mean(e_w / e_u) < 0.5


@pytest.mark.parametrize("backend", _backends())
def test_ransac_rejects_a_wrong_view_dlt_is_biased(rig, backend):
    X, uv, conf = _scene(rig, n_frames=20, seed=1)
    rng = np.random.default_rng(5)
    noisy = uv + rng.normal(size=uv.shape) * 1.0
    noisy[:, 4] += np.array([50.0, 0.0])  # view 4 is off by 50 px on every keypoint
    opt = TriangulationOptions(inlier_threshold_px=8.0, backend=backend)
    rob = triangulate(rig, noisy, conf, opt)
    dlt = triangulate(rig, noisy, conf, TriangulationOptions(ransac=False, backend=backend))
    e_rob = np.linalg.norm(rob.points - X, axis=-1)
    e_dlt = np.linalg.norm(dlt.points - X, axis=-1)
    assert not rob.used[:, 4].any()  # the wrong view is never an inlier
    assert rob.used[:, [0, 1, 2, 3, 5, 6, 7, 8, 9]].mean() > 0.97
    assert np.mean(e_rob) < 0.5e-3 and np.mean(e_dlt) > 3 * np.mean(e_rob)
    assert np.all(dlt.used[:, 4])
    assert np.median(rob.reprojection_error_px) < 2.5 < np.median(dlt.reprojection_error_px)
    # exhaustive and adaptive RANSAC agree here; a hypothesis cap of one round still finds a clean pair
    full = triangulate(rig, noisy, conf, TriangulationOptions(inlier_threshold_px=8.0, success_probability=1.0,
                                                              backend=backend))
    capped = triangulate(rig, noisy, conf, TriangulationOptions(inlier_threshold_px=8.0, max_hypotheses=5,
                                                                backend=backend))
    for other in (full, capped):
        assert np.array_equal(other.used, rob.used)
        assert np.max(np.abs(other.points - rob.points)) < 1e-12


def test_ransac_two_wrong_views_and_missing(rig):
    X, uv, conf = _scene(rig, n_frames=10, seed=2)
    noisy = uv.copy()
    noisy[:, 1] += 60.0
    noisy[:, 8, :, 1] -= 45.0
    noisy[0, 3] = np.nan  # a missing view in frame 0
    conf[1, 5] = np.nan
    tri = triangulate(rig, noisy, conf, TriangulationOptions(inlier_threshold_px=5.0))
    assert np.max(np.linalg.norm(tri.points - X, axis=-1)) < 1e-9
    assert not tri.used[:, [1, 8]].any()
    assert not tri.used[0, 3].any() and not tri.used[1, 5].any()
    assert np.all(tri.n_views[2:] == 8) and np.all(tri.n_views[:2] == 7)


def test_empty_inputs():
    rig = make_rig(SynthRigOptions(n_cameras=3), seed=0)
    for b in _backends():
        t = triangulate(rig, np.zeros((0, 3, 21, 2)), np.zeros((0, 3, 21)), TriangulationOptions(backend=b))
        assert t.points.shape == (0, 21, 3) and t.used.shape == (0, 3, 21)
        t = triangulate(rig, np.ones((2, 3, 0, 2)), np.ones((2, 3, 0)), TriangulationOptions(backend=b))
        assert t.points.shape == (2, 0, 3)


def test_too_few_views_and_missing(rig):
    X, uv, conf = _scene(rig, n_frames=3)
    uv[0, 1:, 0] = np.nan  # keypoint 0 of frame 0 seen by view 0 only
    conf[1, 2:, 5] = 0.1  # keypoint 5 of frame 1: two usable views
    uv[2, :, 7] = np.nan  # keypoint 7 of frame 2: nowhere
    tri = triangulate(rig, uv, conf)
    assert np.all(np.isnan(tri.points[0, 0])) and tri.status[0, 0] == TriangulationStatus.TOO_FEW_VIEWS
    assert tri.n_valid[0, 0] == 1 and tri.n_views[0, 0] == 0 and not tri.used[0, :, 0].any()
    assert np.isnan(tri.reprojection_error_px[0, 0]) and np.isnan(tri.uncertainty[0, 0])
    assert tri.status[2, 7] == TriangulationStatus.TOO_FEW_VIEWS and tri.n_valid[2, 7] == 0
    assert tri.ok[1, 5] and tri.n_views[1, 5] == 2
    assert np.linalg.norm(tri.points[1, 5] - X[1, 5]) < 1e-9
    strict = triangulate(rig, uv, conf, TriangulationOptions(min_views=3))
    assert strict.status[1, 5] == TriangulationStatus.TOO_FEW_VIEWS
    others = np.ones((3, 21), bool)
    others[0, 0] = others[1, 5] = others[2, 7] = False
    assert np.all(tri.ok[others]) and np.max(np.abs(tri.points[others] - X[others])) < 1e-9
    summary = tri.summary()
    assert summary["too_few_views"] == 2 and summary["ok"] == 61


def test_uncertainty_grows_when_views_are_removed(rig):
    X, uv, conf = _scene(rig, n_frames=1, n_kp=30, seed=4)
    uncs = []
    for n in (10, 6, 4, 2):
        c = conf.copy()
        c[:, n:] = 0.0
        tri = triangulate(rig, uv, c)
        assert np.all(tri.n_views == n)
        uncs.append(tri.uncertainty[0])
    uncs = np.array(uncs)
    assert np.all(np.diff(uncs, axis=0) > 0)
    # at the floor σ = 0.5 px, a 10-view point at ~0.75 m with f ≈ 2300 px: well under a millimetre
    assert np.all(uncs[0] < 1e-3) and np.all(uncs[0] > 1e-5)
    # noise raises the residual-based σ above the floor: the uncertainty tracks the real error
    rng = np.random.default_rng(0)
    Xm, uvm, cm = _scene(rig, n_frames=200, seed=6)
    tri = triangulate(rig, uvm + rng.normal(size=uvm.shape) * 6.0, cm)
    err = np.sqrt(np.mean(np.sum((tri.points - Xm) ** 2, axis=-1)))
    assert 0.5 < np.mean(tri.uncertainty) / err < 2.0


def test_shapes_validated(rig):
    X, uv, conf = _scene(rig, n_frames=2)
    with pytest.raises(ValueError, match=r"9 cameras"):
        triangulate(list(rig)[:9], uv, conf)
    with pytest.raises(ValueError, match=r"confidence: expected shape \(2, 10, 21\)"):
        triangulate(rig, uv, conf[:, :, :20])
    with pytest.raises(ValueError, match=r"points_2d: expected shape"):
        triangulate(rig, uv[..., :1], conf)
    with pytest.raises(ValueError, match="min_views"):
        TriangulationOptions(min_views=1)
    tri = triangulate(rig, uv, None)  # no confidences: all usable
    assert np.max(np.abs(tri.points - X)) < 1e-9


def test_pair_schedule_rounds():
    for v in (2, 3, 4, 7, 10):
        pairs = pair_schedule(v)
        assert sorted(pairs) == [(i, j) for i in range(v) for j in range(i + 1, v)]
        r = v // 2
        for s in range(0, len(pairs), r):
            rnd = [x for p in pairs[s:s + r] for x in p]
            assert len(rnd) == len(set(rnd))


def test_threshold_scales_with_image(rig):
    opt = TriangulationOptions()
    assert opt.thresholds_px(list(rig))[0] == pytest.approx(25.6)
    small = rig.scaled(0.25)
    assert opt.thresholds_px(list(small))[0] == pytest.approx(6.4)
    X, uv, conf = _scene(small, n_frames=2)
    tri = triangulate(small, uv, conf)
    assert np.max(np.abs(tri.points - X)) < 1e-9


def test_numba_backend_matches_numpy(rig):
    pytest.importorskip("numba")
    X, uv, conf = _scene(rig, n_frames=30, seed=7)
    rng = np.random.default_rng(3)
    uv = uv + rng.normal(size=uv.shape) * 2.0
    uv[:, 6] += 40.0  # a wrong view
    uv[np.arange(30), rng.integers(0, 10, 30), 3] = np.nan  # missing detections
    conf[:, 2, :5] = 0.3
    conf[0, 1:, 9] = 0.0  # a keypoint with one usable view
    for opt in (dict(inlier_threshold_px=10.0), dict(ransac=False, weighted=False), dict(max_hypotheses=3)):
        a = triangulate(rig, uv, conf, TriangulationOptions(backend="numpy", **opt))
        b = triangulate(rig, uv, conf, TriangulationOptions(backend="numba", **opt))
        assert np.array_equal(a.status, b.status) and np.array_equal(a.used, b.used)
        assert np.array_equal(a.n_views, b.n_views) and np.array_equal(a.n_valid, b.n_valid)
        ok = a.ok
        assert np.max(np.abs(a.points[ok] - b.points[ok])) < 1e-12
        assert np.allclose(a.uncertainty[ok], b.uncertainty[ok], rtol=1e-9)
        assert np.allclose(a.reprojection_error_px[ok], b.reprojection_error_px[ok], rtol=1e-9, atol=1e-12)
        assert np.all(np.isnan(b.points[~ok]))
    assert not a.ok[0, 9]
    with pytest.raises(ValueError, match="backend"):
        TriangulationOptions(backend="cuda")
    # threads over row blocks give the same result as one thread
    Xb, uvb, cb = _scene(rig, n_frames=420, seed=8)
    uvb += rng.normal(size=uvb.shape)
    uvb[:, 3] -= 30.0
    one = triangulate(rig, uvb, cb, TriangulationOptions(backend="numba", threads=1))
    two = triangulate(rig, uvb, cb, TriangulationOptions(backend="numba", threads=2))
    assert np.array_equal(one.points, two.points) and np.array_equal(one.used, two.used)


def test_simulated_detector_outliers_rejected():
    """The synthetic world's detector (noise, low-confidence occlusions, 10 % outliers) at image scale 0.25."""
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions, detect

    rig = make_rig(SynthRigOptions(), seed=1).scaled(0.25)  # 512×384
    rng = np.random.default_rng(11)
    # the oracle model: a RANSAC test needs known pixel noise and flagged outliers on random points (not a hand,
    # so no hand box, bias or misses: the honest model does not apply)
    det_opt = SimulatedDetectorOptions(oracle=True, noise_px=0.75, outlier_rate=0.10, outlier_box_px=15.0)
    F = 40
    X = np.array([0.0, 0.0, 0.15]) + rng.uniform(-0.06, 0.06, (F, 1, 3)) + rng.uniform(-0.07, 0.07, (F, 21, 3))
    pts = np.empty((F, len(rig), 21, 2))
    conf = np.empty((F, len(rig), 21))
    out = np.zeros((F, len(rig), 21), bool)
    for f in range(F):
        for v, cam in enumerate(rig):
            d = detect(cam, X[f], [], rng, det_opt)
            pts[f, v], conf[f, v], out[f, v] = d.points, d.confidence, d.outlier
    truth_uv = np.stack([rig.project(X[f])[0] for f in range(F)])  # (F, V, 21, 2)
    far = out & (np.linalg.norm(pts - truth_uv, axis=-1) > 10.0)  # outliers well off the truth
    assert far[conf >= 0.6].sum() > 20
    rob = triangulate(rig, pts, conf)
    dlt = triangulate(rig, pts, conf, TriangulationOptions(ransac=False))
    assert not np.any(rob.used & far)
    e_rob = np.linalg.norm(rob.points - X, axis=-1)
    e_dlt = np.linalg.norm(dlt.points - X, axis=-1)
    assert np.all(rob.ok) and np.mean(e_rob) < 1.0e-3 and np.mean(e_dlt) > 2 * np.mean(e_rob)
    assert np.percentile(e_rob, 99) < 3e-3 < np.percentile(e_dlt, 99)


@pytest.mark.parametrize("backend", _backends())
def test_no_consensus_flagged(rig, backend):
    X, uv, conf = _scene(rig, n_frames=2, seed=10)
    conf[:, 4:] = 0.0  # four usable views ...
    bad = uv.copy()
    bad[:, 2] += np.array([90.0, 0.0])  # ... two of them wrong in different ways
    bad[:, 3] += np.array([0.0, -90.0])
    opt = TriangulationOptions(min_views=3, inlier_threshold_px=10.0, backend=backend)
    tri = triangulate(rig, bad, conf, opt)
    assert np.all(tri.status == TriangulationStatus.NO_CONSENSUS)
    assert np.all(np.isnan(tri.points)) and not tri.used.any() and np.all(tri.n_valid == 4)
    # with two views enough, the consistent pair is kept
    two = triangulate(rig, bad, conf, TriangulationOptions(inlier_threshold_px=10.0, backend=backend))
    assert np.all(two.ok) and np.all(two.used[:, :2]) and not two.used[:, 2:].any()
    assert np.max(np.abs(two.points - X)) < 1e-9
