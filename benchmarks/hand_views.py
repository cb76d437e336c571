"""Table 1 of the paper: 3D hand joint error with 4, 6, 8 and 10 views, on synthetic squeeze sequences.

Ground truth: hand motions planned by the synthetic world (``hmdo_geom.synth.sequence.plan_motion``,
squeeze interactions with procedural dolls, 110 fps); no images are rendered. 2D detections come from
the SIMULATED detector (``hmdo_geom.synth.keypoints.detect_frame``), the true keypoints projected into
the paper's 10-camera rig at 2048×1536, with the doll (rigidly posed, not deformed: a stand-in for the
deformed one) hiding keypoints, under two models, side by side:

- ``simulated (honest)`` (the default): MediaPipe's measured statistics
  (``benchmarks/detector_statistics.py``): missed hands (more when hidden), left/right swaps, per-joint
  bias, AR(1) noise across frames, a heavy tail, and one score per hand that says nothing about which
  keypoints are hidden. The tracker's σ (fit and RANSAC threshold) is the model's median per-joint
  spread times the hand's median box;
- ``simulated (oracle)``: the former model. Gaussian noise i.i.d. per frame at the real detector's robust
  per-axis error relative to the hand box (MediaPipe on ``../shared/data/hands``,
  ``benchmarks/hand_detect_real.measure_real_detector``; when MediaPipe or the data are unavailable, the
  floor alone) times the hand's median box size ``max(w, h)``, never below σ = 6 px with 10 % outliers,
  and hidden keypoints and outliers flagged by a low confidence, which the tracker's 0.6 threshold drops.

The views used for 4/6/8 are a spread subset: farthest-point sampling of the camera directions seen
from the workspace centre, from ``cam_00``. Each row runs the tracking driver
(:func:`hmdo_geom.hand.track.track_hands`: triangulation with RANSAC, warm-started fit, One-Euro
smoothing) and reports the mean ± std of the 3D error of the 21 keypoints (mm) over every frame of
every sequence, for plain triangulation (finite points only; the fraction is given), the per-frame
fit and the smoothed track, beside the paper's 14.75 / 10.66 / 7.31 / 5.58 mm.

Speed: B1's triangulation rows (``benchmarks/hand_triangulation.speed_rows``, aniposelib as the peer
in the same process) and the warm-started fit's ms per frame, measured here. The machine is shared:
read ratios, not absolute times. Run::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/hand_views.py [--sequences 3 --frames 40] [--no-peer]
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # ahead of this script's folder: benchmarks/calibration.py must not shadow the package

from hmdo_geom.hand.fit import FitOptions, fit_hand  # noqa: E402
from hmdo_geom.hand.kp2d import Keypoints2D  # noqa: E402
from hmdo_geom.hand.model import HandModel  # noqa: E402
from hmdo_geom.hand.track import TrackOptions, read_track, track_hands  # noqa: E402
from hmdo_geom.hand.triangulate import TriangulationOptions  # noqa: E402
from hmdo_geom.suite.context import spread_views  # noqa: E402  (also used by the benchmark suite's Table 1)

PAPER_MM = {4: 14.75, 6: 10.66, 8: 7.31, 10: 5.58}
FLOOR_SIGMA_PX = 6.0  # at 2048×1536
FLOOR_OUTLIERS = 0.10
DOLLS = ("tiger", "rabbit", "dog", "ox", "horse", "monkey")


def _benchmark_module(name: str):
    """Import ``benchmarks/<name>.py`` by path (a site-packages ``benchmarks`` package may shadow ours)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"hmdo_bench_{name}", REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def noise_model(rig, box_px: float, data_root: Path | None) -> dict:
    """σ (px) and outlier rate from the real detector, scaled to the hand box, floored (module notes)."""
    rel, rate, source = None, None, "floor (real detector not measured)"
    if data_root is not None and (data_root / "hands").is_dir():
        try:
            res = _benchmark_module("hand_detect_real").measure_real_detector(data_root)
            rel = float(res["overall"]["sigma_rel_robust"])
            rate = float(res["overall"]["outlier_rate"])
            source = (f"MediaPipe on {data_root / 'hands'}: σ/box {rel:.4f} per axis, outliers {100 * rate:.1f} %, "
                      f"PCK@0.2 {res['overall']['pck']:.3f}")
        except Exception as exc:  # mediapipe missing or failing: use the floor, and say so
            source = f"floor (real detector unavailable: {type(exc).__name__}: {str(exc).splitlines()[0][:80]})"
    scale = rig.cameras[0].size_wh[0] / 2048.0
    sigma = max(FLOOR_SIGMA_PX * scale, (rel or 0.0) * box_px)
    return {"sigma_px": sigma, "outlier_rate": max(FLOOR_OUTLIERS, rate or 0.0), "source": source,
            "sigma_rel": rel, "box_px": box_px}


def make_sequences(model: HandModel, n_seq: int, n_frames: int):
    """[(θ (F, 28), world dolls [TriMesh] per frame)] of squeeze motions with different dolls and seeds."""
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.sequence import plan_motion

    seqs = []
    for s in range(n_seq):
        doll = make_doll(DOLLS[s % len(DOLLS)], seed=s, target_vertices=6000)
        mo = plan_motion(model, doll, "squeeze", n_frames=n_frames, seed=s)
        seqs.append((DOLLS[s % len(DOLLS)], mo.theta, [doll.transformed(R, t) for R, t in
                                                      zip(mo.object_R, mo.object_t, strict=True)]))
    return seqs


def oracle_options(sigma_px: float, outlier_rate: float, box_px: float):
    """The oracle model at the given noise (module notes)."""
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions

    return SimulatedDetectorOptions(oracle=True, noise_px=sigma_px, occluded_noise_px=2.5 * sigma_px,
                                    outlier_rate=outlier_rate, outlier_box_px=0.5 * box_px)


def honest_sigma_px(options, box_px: float) -> float:
    """The honest model's median per-joint per-axis spread at the hand's median box, pixels."""
    return float(np.median(options.spread_rel)) * box_px


def detections(model, rig, seqs, options, seed: int):
    """Per sequence a Keypoints2D of all cameras (the right hand; a view where it is missed or labelled left
    has none) and the true keypoints (F, 21, 3). The detector's AR(1) state runs through each sequence."""
    from hmdo_geom.synth.keypoints import definition_keypoints, detect_frame

    rng = np.random.default_rng(seed)
    cams = list(rig)
    out = []
    for _, theta, dolls in seqs:
        F = len(theta)
        pts = np.full((F, len(cams), 1, 21, 2), np.nan)
        conf = np.zeros((F, len(cams), 1, 21))
        truth = np.stack([model.keypoints(t) for t in theta])
        raw = None
        for f in range(F):
            # the honest model centres on the true pose's MediaPipe keypoints (its 3D keypoint definition)
            hand = {"hand": "right", "keypoints": truth[f], "occluders": [dolls[f]],
                    "detector_keypoints": definition_keypoints(model, theta[f], options)}
            views, raw = detect_frame(cams, [hand], rng, options, previous=raw)
            for v, c in enumerate(cams):
                for det in views[c.name]:
                    if det["hand"] == "right":
                        pts[f, v, 0] = det["points"]
                        conf[f, v, 0] = det["confidence"]
        kp = Keypoints2D(frames=np.arange(F), cameras=tuple(c.name for c in cams), hands=("right",), points=pts,
                         confidence=conf, backend="simulated", model=options.model)
        out.append((kp, truth))
    return out


def mediapipe_data(sessions: list[Path], work: Path) -> dict:
    """MediaPipe's detections on rendered sessions (cached by ``benchmarks/keypoint_definition.py``) and each
    session's true model keypoints: ``{"data": [(Keypoints2D, (F, 21, 3))], "model", "rig", "describe"}``.

    The sessions must share one rig (the synthetic 10-camera rig at the render's scale)."""
    from hmdo_geom.rig import load_rig

    kd = _benchmark_module("keypoint_definition")
    work.mkdir(parents=True, exist_ok=True)
    rig = load_rig(sessions[0] / "truth" / "rig.json")
    data, model = [], None
    for s in sessions:
        r = load_rig(s / "truth" / "rig.json")
        if list(r.names) != list(rig.names) or any(not np.allclose(c.K, d.K) or not np.allclose(c.t, d.t)
                                                   for c, d in zip(r, rig, strict=True)):
            raise ValueError(f"{s}: truth/rig.json: expected the rig of {sessions[0]}")
        model, thetas, side = kd.session_truth(s)
        if side != "right":
            raise ValueError(f"{s}: truth/hand_poses.json: expected a right hand, got {side}")
        kp = kd.mediapipe_keypoints(s, rig, work)
        keep = [f for f in kp.frames if int(f) in thetas]
        kp = kp.for_frames(keep)
        truth = np.stack([model.keypoints(thetas[int(f)]) for f in kp.frames])
        data.append((Keypoints2D(frames=np.arange(kp.n_frames), cameras=kp.cameras, hands=kp.hands,
                                 points=kp.points, confidence=kp.confidence, backend=kp.backend, model=kp.model)
                     if "right" in kp.hands else kp, truth))
    n = sum(len(t) for _, t in data)
    return {"data": data, "model": model, "rig": rig,
            "describe": f"{len(sessions)} rendered sessions, {n} frames, {rig.cameras[0].size_wh[0]}×"
                        f"{rig.cameras[0].size_wh[1]}, MediaPipe 0.10.14 multi-view; tracker σ 2 px (the pipeline's)"}


def detection_summary(data) -> dict:
    """Views where the right hand is reported, and keypoints at confidence ≥ 0.6 (the tracker's threshold)."""
    conf = np.concatenate([kp.confidence[:, :, 0] for kp, _ in data])  # (F, V, 21)
    return {"views_found": float((conf.max(axis=2) > 0).mean()), "kp_usable": float((conf >= 0.6).mean())}


def hand_box_px(model, rig, seqs) -> float:
    """Median over views and frames of ``max(w, h)`` of the projected true keypoints' box, pixels."""
    sizes = []
    for _, theta, _ in seqs:
        for t in theta[:: max(1, len(theta) // 8)]:
            X = model.keypoints(t)
            for c in rig:
                uv, _ = c.project(X)
                sizes.append(float(np.max(np.ptp(uv, axis=0))))
    return float(np.median(sizes))


def run_views(model, rig, data, views: list[int], sigma_px: float, workdir: Path, definition: str = "model",
              noise_px: float | None = None) -> dict:
    """Track every sequence with the given views; errors (mm) of triangulation, fit and smoothed track.

    ``definition``: the fit's keypoint definition (``model``: map off; ``mediapipe``: on); ``noise_px``: the
    RANSAC threshold's σ when it differs from the fit's (the pipeline's 2 px for MediaPipe on renders)."""
    cams = [rig.cameras[i] for i in views]
    names = [c.name for c in cams]
    e_tri, e_fit, e_trk, e_j, fit_ms, n_tri, n_all, flagged = [], [], [], [], [], 0, 0, 0
    # the RANSAC inlier threshold follows the detector's noise: 4σ (B1's default, 1 % of the diagonal, is
    # 25.6 px: below the real detector's σ scaled to the rig)
    thr = max(4.0 * (noise_px or sigma_px), 0.01 * float(np.hypot(*cams[0].size_wh)))
    opts = TrackOptions(triangulation=TriangulationOptions(min_confidence=0.6, ransac=True, inlier_threshold_px=thr),
                        fit=FitOptions(sigma_px=sigma_px), write_meshes=False, keypoint_definition=definition)
    for i, (kp, truth) in enumerate(data):
        out = workdir / f"v{len(views)}_s{i}_{definition}"
        track_hands(cams, kp.for_cameras(names), out, model=model, fps=110.0, options=opts)
        tr = read_track(out)["right"]
        from hmdo_geom.fileio import read_json

        doc = read_json(out / "hand" / "track.json")["hands"][0]["frames"]
        for f, e in enumerate(doc):
            tri = np.array([[np.nan if v is None else v for v in p] for p in e["keypoints_triangulated"]])
            ok = np.isfinite(tri).all(axis=1)
            n_tri += int(ok.sum())
            n_all += 21
            e_tri.append(np.linalg.norm(tri[ok] - truth[f][ok], axis=1))
            if e["theta_raw"] is not None:
                e_fit.append(np.linalg.norm(model.keypoints(np.array(e["theta_raw"])) - truth[f], axis=1))
            if e["status"] != "tracked":
                flagged += 1
            else:
                fit_ms.append(e["timings_ms"]["fit"])
        ok = np.isfinite(tr["keypoints"]).all(axis=(1, 2))
        e_trk.append(np.linalg.norm(tr["keypoints"][ok] - truth[ok], axis=2).ravel())
        joints_true = truth[:, [k for k in range(21) if k not in (4, 8, 12, 16, 20)]]
        e_j.append(np.linalg.norm(tr["joints"][ok] - joints_true[ok], axis=2).ravel())

    def ms(x):
        x = np.concatenate(x) * 1e3 if x else np.array([np.nan])
        return float(np.mean(x)), float(np.std(x))

    return {"views": views, "tri": ms(e_tri), "tri_finite": n_tri / max(n_all, 1), "fit": ms(e_fit),
            "track": ms(e_trk), "joints16": ms(e_j), "flagged": flagged,
            "fit_ms_median": float(np.median(fit_ms)) if fit_ms else float("nan")}


def fit_speed(model, rig, data, sigma_px: float, repeats: int = 3) -> dict:
    """Warm-started fit, ms per frame (10 views), best of ``repeats`` passes over one sequence: wall clock and
    process CPU time (single-threaded with OMP_NUM_THREADS=1; on a shared machine the CPU time is the cost)."""
    from hmdo_geom.hand.triangulate import triangulate

    kp, truth = data[0]
    cams = list(rig)
    thr = max(4.0 * sigma_px, 0.01 * float(np.hypot(*cams[0].size_wh)))
    tri = triangulate(cams, kp.points[:, :, 0], kp.confidence[:, :, 0], TriangulationOptions(inlier_threshold_px=thr))
    o = FitOptions(sigma_px=sigma_px)
    first = fit_hand(model, cams, kp.points[0, :, 0], kp.confidence[0, :, 0], tri.points[0], options=o)
    t_palm = first.time_s
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        th = first.theta
        t0, c0 = time.perf_counter(), time.process_time()
        for f in range(1, kp.n_frames):
            mask = np.where(tri.ok[f][None], tri.used[f], True)
            fit = fit_hand(model, cams, kp.points[f, :, 0], kp.confidence[f, :, 0], tri.points[f], theta0=th,
                           view_mask=mask, options=o)
            th = fit.theta
        best = min(best, (time.perf_counter() - t0) / max(kp.n_frames - 1, 1))
        best_cpu = min(best_cpu, (time.process_time() - c0) / max(kp.n_frames - 1, 1))
    return {"warm_ms": 1e3 * best, "warm_cpu_ms": 1e3 * best_cpu, "palm_init_ms": 1e3 * t_palm}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", type=int, default=3)
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=40,
                    help="frames per squeeze sequence (110 fps)")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--no-real", action="store_true", help="skip the real-detector measurement (use the floor)")
    ap.add_argument("--no-peer", action="store_true", help="skip aniposelib in the triangulation speed rows")
    ap.add_argument("--speed-frames", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mediapipe-sessions", nargs="+", type=Path, default=None, metavar="SESSION",
                    help="rendered synthetic sessions (hmdo synth sequence) for the MediaPipe rows")
    ap.add_argument("--mediapipe-work", type=Path, default=None,
                    help="cache of MediaPipe's detections (benchmarks/keypoint_definition.py --work)")
    ap.add_argument("--no-simulated", action="store_true", help="only the MediaPipe rows")
    ap.add_argument("--no-speed", action="store_true", help="skip the speed rows")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    from hmdo_geom.synth.rig import make_rig

    t0 = time.perf_counter()
    rig = make_rig(seed=0)
    model = HandModel.build("right")
    seqs = make_sequences(model, a.sequences, a.frames)
    box = hand_box_px(model, rig, seqs)
    noise = noise_model(rig, box, None if a.no_real else a.data)
    print(f"Table 1 — {a.sequences} squeeze sequences × {a.frames} frames (dolls {[s[0] for s in seqs]}), "
          f"rig 10 × {rig.cameras[0].size_wh[0]}×{rig.cameras[0].size_wh[1]}, hand box {box:.0f} px")
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions

    honest = SimulatedDetectorOptions()
    models = [(honest, honest_sigma_px(honest, box), ("model", "mediapipe")),
              (oracle_options(noise["sigma_px"], noise["outlier_rate"], box), noise["sigma_px"], ("model",))]
    print(f"detector models: {honest.model} (MediaPipe's statistics, benchmarks/detector_statistics.py; tracker σ = "
          f"{models[0][1]:.2f} px) and {models[1][0].model} (noise: {noise['source']}; σ = {noise['sigma_px']:.2f} px, "
          f"outliers {100 * noise['outlier_rate']:.0f} %)")
    subsets = {n: spread_views(rig, n) for n in (4, 6, 8, 10)}
    print("views: " + "; ".join(f"{n}: {[rig.cameras[i].name for i in v]}" for n, v in subsets.items()))
    head = (f"{'detector model':>18s} {'map':>9s} {'σ px':>6s} {'views':>5s} {'paper mm':>9s} "
            f"{'triangulation mm':>17s} {'finite':>7s} "
            f"{'fit mm':>12s} {'tracked mm':>12s} {'joints16 mm':>12s} {'flagged':>7s} {'fit ms':>7s}")
    print(head)
    print("-" * len(head))
    results = []
    speed = None
    with tempfile.TemporaryDirectory() as tmp:
        runs = []
        if not a.no_simulated:
            runs = [(opts.model, detections(model, rig, seqs, opts, a.seed), model, rig, subsets, sigma, None, defs,
                     opts) for opts, sigma, defs in models]
        if a.mediapipe_sessions:
            mp = mediapipe_data(a.mediapipe_sessions, a.mediapipe_work or Path(tmp) / "mediapipe")
            runs.append(("MediaPipe (renders)", mp["data"], mp["model"], mp["rig"],
                         {n: spread_views(mp["rig"], n) for n in (4, 6, 8, 10)}, 2.0, 2.0, ("model", "mediapipe"),
                         None))
            print(f"MediaPipe rows: {mp['describe']}")
        for name, data, mdl, rg, subs, sigma, noise_px, defs, opts in runs:
            summ = detection_summary(data)
            print(f"{name}: hand reported in {100 * summ['views_found']:.1f} % of the views; "
                  f"{100 * summ['kp_usable']:.1f} % of the keypoints at confidence ≥ 0.6")
            for d in defs:
                for n, views in subs.items():
                    r = run_views(mdl, rg, data, views, sigma, Path(tmp) / name.replace(" ", "_"), definition=d,
                                  noise_px=noise_px)
                    results.append((f"{name}, map {'on' if d != 'model' else 'off'}", n, r))
                    print(f"{name:>18s} {'on' if d != 'model' else 'off':>9s} {sigma:6.2f} {n:5d} {PAPER_MM[n]:9.2f} "
                          f"{r['tri'][0]:8.2f} ± {r['tri'][1]:5.2f} "
                          f"{100 * r['tri_finite']:6.1f}% {r['fit'][0]:5.2f} ± {r['fit'][1]:4.2f} "
                          f"{r['track'][0]:5.2f} ± {r['track'][1]:4.2f} {r['joints16'][0]:5.2f} ± "
                          f"{r['joints16'][1]:4.2f} {r['flagged']:7d} {r['fit_ms_median']:7.1f}", flush=True)
            if opts is not None and opts.oracle and not a.no_speed:
                speed = fit_speed(model, rig, data, sigma)
    for name in dict.fromkeys(m for m, _, _ in results):
        full = [r for m, n, r in results if m == name]
        below = all(r["track"][0] < PAPER_MM[n] for (m, n, r) in results if m == name)
        trend = all(full[i]["track"][0] > full[i + 1]["track"][0] for i in range(len(full) - 1))
        print(f"{name}: below the paper at every view count: {below}; decreasing with views: {trend}")
    if speed is not None:
        print(f"\nHand fit speed (10 views, warm start from the previous frame, best of 3 passes; goal ≤ 50 ms): "
              f"{speed['warm_ms']:.1f} ms/frame wall, {speed['warm_cpu_ms']:.1f} ms/frame CPU; first frame (palm "
              f"alignment) {speed['palm_init_ms']:.1f} ms wall")
    if a.no_speed:
        print(f"\n({time.perf_counter() - t0:.0f} s)")
        return 0
    print("\nTriangulation speed (B1's rows: 21 keypoints × 10 views, σ 2 px + one wrong view per frame)")
    try:
        tri_bench = _benchmark_module("hand_triangulation")
        print(tri_bench.format_rows(tri_bench.speed_rows(a.speed_frames, peer=not a.no_peer)))
    except Exception as exc:  # B1's benchmark is separate work: report, do not lose the table above
        print(f"benchmarks/hand_triangulation.py failed: {type(exc).__name__}: {str(exc).splitlines()[0]}")
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
