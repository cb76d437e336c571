"""Calibration benchmark: prints a table (never run as a test).

1. Synthetic rig (default: the paper's 10 cameras × 100 frames, rendered ChArUco board at --scale 0.5,
   i.e. 1024×768, the board shown to a random camera each frame and kept above the table): errors of the
   calibrated rig against the true one, and the time of detection + calibration (rendering excluded, the
   session is cached in --work), for the global bundle adjustment in pycolmap (the default) and in our
   scipy Levenberg–Marquardt on the same detections, beside aniposelib's ``CameraGroup.calibrate_rows``
   (when aniposelib is installed; it is a benchmark-only peer) and the feature-based (SfM) path.
2. Real: OpenCV's stereo chessboard set (../shared/data/calib/opencv_stereo): left fx, RMS, baseline
   against the published figures and the reference files.

``--two-sided``: the synthetic ring instead sees a two-sided board held upright and turned about the
vertical (± ``--max-yaw-deg``, tilted up to ``--tilt``), so the cameras behind it see only its mirrored
back print; the table adds the same detections calibrated with the true intrinsics held fixed, and the
session read with a one-sided board definition (which cannot connect the rig). aniposelib and SfM rows
are left out.

Usage::

    .venv/bin/python benchmarks/calibration.py [--cameras 10] [--frames 100] [--scale 0.5] [--sfm-frames 6] [--work DIR]
    .venv/bin/python benchmarks/calibration.py --two-sided [--max-yaw-deg 60] [--max-elevation-deg 40] ...
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

# this script is named like the package it measures: keep its own folder off the import path
sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from calibration.boards import Board  # noqa: E402
from calibration.bundle import BundleBackend, BundleOptions, calibrate_rig  # noqa: E402
from calibration.detect import DetectOptions, SessionDetections, detect_board, detect_session  # noqa: E402
from calibration.diagnostics import compare_rigs, metric_check  # noqa: E402
from hmdo_geom.dataset import read_session  # noqa: E402
from hmdo_geom.fileio import read_image  # noqa: E402
from hmdo_geom.rig import Rig, load_rig  # noqa: E402

BOARD = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)
TWO_SIDED = replace(BOARD, two_sided=True)


def synthetic(args) -> list[dict]:
    from hmdo_geom.synth.board import BoardSessionOptions, write_board_session
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    two = args.two_sided
    board = TWO_SIDED if two else BOARD
    root = Path(args.work) / (f"board_{args.cameras}x{args.frames}_s{args.scale}_r{args.spread}_t{args.tilt}"
                              + (f"_upright_y{args.max_yaw_deg}_e{args.max_elevation_deg}" if two else
                                 f"{'_face' if args.face else ''}_above"))
    elevation = (SynthRigOptions().elevation_range_deg[0], args.max_elevation_deg) if two \
        else SynthRigOptions().elevation_range_deg
    rig = make_rig(SynthRigOptions(n_cameras=args.cameras, elevation_range_deg=elevation), seed=0)
    t0 = time.perf_counter()
    opts = BoardSessionOptions(n_frames=args.frames, scale=args.scale, center_spread=args.spread,
                               max_tilt_deg=args.tilt, face_cameras=args.face and not two, min_height=0.0,
                               upright=two, max_yaw_deg=args.max_yaw_deg)
    res = write_board_session(root, rig, board, options=opts, seed=0, workers=2)
    t_render = time.perf_counter() - t0
    true = load_rig(root / "truth" / "rig.json")
    t0, c0 = time.perf_counter(), time.process_time()
    dets = detect_session(read_session(root), board, options=DetectOptions(workers=2))
    t_det, c_det = time.perf_counter() - t0, time.process_time() - c0
    runs = [("hmdo calib, pycolmap rig BA (default; OPENCV, k3 = 0)", {}, BundleOptions()),
            ("hmdo calib, scipy LM rig BA (k3 refined)", {}, BundleOptions(backend=BundleBackend.SCIPY))]
    if two:
        runs.append(("hmdo calib, pycolmap rig BA, true intrinsics fixed (extrinsics only)", {"initial": true},
                     BundleOptions(refine_intrinsics=False)))
    rows = [calibration_row(label, dets, board, true, t_det, c_det, bo, **kw) for label, kw, bo in runs]
    if two:
        one = detect_session(read_session(root), BOARD, options=DetectOptions(workers=2))
        rows.append(calibration_row("same session, board read as one-sided", one, BOARD, true, t_det, c_det,
                                    BundleOptions()))
        print("\n| camera | usable views | of them back face | frames it faces the back (truth) |")
        print("|---|---:|---:|---:|")
        for c in dets.cameras:
            u = dets.usable(c)
            print(f"| {c} | {len(u)} | {sum(d.face == 'back' for d in u)} | {len(res['visible_back'].get(c, []))} |")
    else:
        rows.append(aniposelib_peer(dets, true, t_det, c_det))
        if args.sfm_frames:
            rows.append(sfm_row(args, rig))
    n_img = sum(len(v) for v in dets.views.values())
    n_ok = sum(len(dets.usable(c)) for c in dets.cameras)
    print(f"\nsynthetic: {args.cameras} cameras × {args.frames} frames at {true[0].size_wh[0]}×{true[0].size_wh[1]} "
          f"(scale {args.scale}){'; two-sided board upright, ring elevations up to ' if two else ''}"
          f"{str(args.max_elevation_deg) + '°' if two else ''}; board found in {n_ok}/{n_img} images; rendering "
          f"took {t_render:.0f} s (untimed); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          f"(wall times inflate with it)")
    return rows


def calibration_row(label: str, dets: SessionDetections, board: Board, true: Rig, t_det: float, c_det: float,
                    bundle_options: BundleOptions, **kw) -> dict:
    """One table row: calibrate ``dets`` and compare with the true rig."""
    t0, c0 = time.perf_counter(), time.process_time()
    cal = calibrate_rig(dets, board, bundle_options=bundle_options, **kw)
    t_cal, c_cal = time.perf_counter() - t0, time.process_time() - c0
    if not cal.ok:
        return {"tool": label, "note": cal.reason}
    s = compare_rigs(cal.rig, true).summary()
    m = metric_check(cal.bundle, board)
    return {"tool": label, **s, "rms_px": cal.bundle.rms_px, "detect_s": t_det, "calib_s": t_cal,
            "cpu_s": c_det + c_cal, "metric_rms_mm": m.get("rms_error_mm", float("nan"))}


def sfm_row(args, rig) -> dict:
    """The feature-based path on a moving textured panel: intrinsics known (fixed), scale from one distance."""
    from calibration.sfm import SfmOptions, calibrate_sfm
    from hmdo_geom.synth.board import BoardSessionOptions, write_texture_session

    root = Path(args.work) / f"texture_{args.cameras}x{args.sfm_frames}_s{args.sfm_scale}_above"
    write_texture_session(root, rig, seed=0, options=BoardSessionOptions(n_frames=args.sfm_frames, scale=args.sfm_scale,
                                                                         max_tilt_deg=35, center_spread=0.10))
    true = load_rig(root / "truth" / "rig.json")
    a, b = true.names[0], true.names[len(true) // 2]
    d = float(np.linalg.norm(true[a].center - true[b].center))
    t0, c0 = time.perf_counter(), time.process_time()
    res = calibrate_sfm(read_session(root), root / "work",
                        options=SfmOptions(intrinsics=true, known_distance=(a, b, d)))
    t, c = time.perf_counter() - t0, time.process_time() - c0
    if not res.ok:
        return {"tool": "hmdo calib sfm", "note": res.reason}
    s = compare_rigs(res.rig, true).summary()
    return {"tool": f"hmdo calib sfm ({args.sfm_frames} frames at scale {args.sfm_scale}, K known, scale {a}-{b})",
            **s, "rms_px": res.rms_px,
            "detect_s": 0.0, "calib_s": t, "cpu_s": c, "metric_rms_mm": float("nan")}


def aniposelib_peer(dets: SessionDetections, true: Rig, t_det: float, c_det: float) -> dict:
    try:
        from aniposelib.boards import CharucoBoard
        from aniposelib.cameras import Camera as ACamera
        from aniposelib.cameras import CameraGroup
    except ImportError as exc:
        return {"tool": "aniposelib", "note": f"not installed ({exc})"}
    import contextlib
    import io

    board = CharucoBoard(BOARD.squares_xy[0], BOARD.squares_xy[1], square_length=BOARD.square_size,
                         marker_length=BOARD.marker_size, marker_bits=4, dict_size=50)
    cams = [ACamera(name=c, size=tuple(dets.size_wh[c])) for c in dets.cameras]
    group = CameraGroup(cams)
    rows = [[{"framenum": d.frame, "corners": d.corners.astype(np.float32).reshape(-1, 1, 2),
              "ids": d.ids.astype(np.int32).reshape(-1, 1)} for d in dets.usable(c)] for c in dets.cameras]
    t0, c0 = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(io.StringIO()):
        err = group.calibrate_rows(rows, board, init_intrinsics=True, init_extrinsics=True, verbose=False)
    t, c_cal = time.perf_counter() - t0, time.process_time() - c0
    from hmdo_geom.camera import Camera
    from hmdo_geom.transforms import rotvec_to_matrix

    est = []
    for c in group.cameras:
        K = np.asarray(c.get_camera_matrix(), np.float64)
        K[0, 1] = 0
        dist = np.zeros(5)
        d = np.asarray(c.get_distortions(), np.float64).reshape(-1)
        dist[: min(5, d.size)] = d[:5]
        est.append(Camera(name=c.get_name(), size_wh=tuple(c.get_size()), K=K, dist=dist,
                          R=rotvec_to_matrix(np.asarray(c.get_rotation(), np.float64).reshape(3)),
                          t=np.asarray(c.get_translation(), np.float64).reshape(3)))
    s = compare_rigs(Rig(cameras=tuple(est)), true).summary()
    return {"tool": "aniposelib calibrate_rows", **s, "rms_px": float(err), "detect_s": t_det, "calib_s": t,
            "cpu_s": c_det + c_cal, "metric_rms_mm": float("nan")}


def real_stereo(shared: Path) -> dict:
    import cv2

    root = shared / "calib" / "opencv_stereo"
    if not root.is_dir():
        return {"note": f"{root} absent"}
    board = Board(type="chessboard", squares_xy=(10, 7), square_size=1.0)
    dets = SessionDetections(cameras=["left", "right"])
    t0 = time.perf_counter()
    for side in dets.cameras:
        for p in sorted(root.glob(f"{side}*.jpg")):
            d = detect_board(read_image(p), board, camera=side, frame=int(p.stem[-2:]), path=str(p))
            dets.views.setdefault(side, {})[d.frame] = d
            dets.size_wh[side] = d.image_size_wh
    cal = calibrate_rig(dets, board)
    t = time.perf_counter() - t0
    fs = cv2.FileStorage(str(root / "reference_extrinsic.yml"), cv2.FILE_STORAGE_READ)
    T_ref = fs.getNode("T").mat().reshape(3)
    fs.release()
    left, right = cal.rig["left"], cal.rig["right"]
    return {"left_fx": left.K[0, 0], "left_cx": left.K[0, 2], "left_cy": left.K[1, 2],
            "intrinsics_rms_left": cal.intrinsics["left"].rms_px, "rig_rms": cal.bundle.rms_px,
            "baseline": float(np.linalg.norm(right.t)), "baseline_ref": float(np.linalg.norm(T_ref)), "T": right.t,
            "seconds": t}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cameras", type=int, default=10)
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=100)
    ap.add_argument("--scale", type=float, default=0.5, help="image scale of the rendered boards (0.5: 1024×768)")
    ap.add_argument("--spread", type=float, default=0.3, help="board centres within this radius, metres")
    ap.add_argument("--tilt", type=float, default=40.0, help="board normal within this angle of a camera, degrees")
    ap.add_argument("--face", action=argparse.BooleanOptionalAction, default=True,
                    help="each frame the board faces a random camera (else it lies face up)")
    ap.add_argument("--two-sided", action="store_true",
                    help="a two-sided board held upright in the ring: cameras behind it see only its back")
    ap.add_argument("--max-yaw-deg", type=float, default=60.0, help="--two-sided: the board's turn about the vertical")
    ap.add_argument("--max-elevation-deg", type=float, default=40.0,
                    help="--two-sided: the ring's highest camera elevation, degrees (an upright board is seen "
                         "obliquely from above)")
    ap.add_argument("--sfm-frames", type=int, default=6, help="frames of the textured-panel SfM run (0: skip)")
    ap.add_argument("--sfm-scale", type=float, default=0.25, help="image scale of the SfM run")
    ap.add_argument("--work", default="/tmp/hmdo_calib_bench", help="where the rendered session is cached "
                    "(rendering 10 × 100 images at scale 0.5 takes ~10 min on 2 idle cores, once)")
    ap.add_argument("--shared", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    rows = synthetic(args)
    print("\n| tool | max rot err (°) | same, rotation gauge from orientations (°) | max centre err (mm) "
          "| max focal err (%) | max pp err (px) | RMS (px) | board lengths RMS (mm) | detect (s) | calibrate (s) "
          "| total (s) | CPU, this process (s) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        if "note" in r:
            print(f"| {r['tool']} | {r['note']} |||||||||||")
            continue
        print(f"| {r['tool']} | {r['max_rotation_deg']:.4f} | {r['max_rotation_gauge_free_deg']:.4f} "
              f"| {r['max_center_mm']:.3f} | {r['max_abs_focal_pct']:.4f} "
              f"| {r['max_principal_px']:.2f} | {r['rms_px']:.3f} | {r['metric_rms_mm']:.3f} | {r['detect_s']:.1f} "
              f"| {r['calib_s']:.1f} | {r['detect_s'] + r['calib_s']:.1f} | {r['cpu_s']:.1f} |")
    ours = [r for r in rows if r["tool"].startswith("hmdo calib,") and "note" not in r]
    peer = [r for r in rows if r["tool"].startswith("aniposelib") and "note" not in r]
    if len(ours) == 2:
        print(f"\ncalibration time ratio scipy LM / pycolmap: {ours[1]['calib_s'] / ours[0]['calib_s']:.2f}")
    if ours and peer:
        print(f"calibration time ratio aniposelib / hmdo (pycolmap): {peer[0]['calib_s'] / ours[0]['calib_s']:.2f}")
    if args.two_sided:
        print("goals (two-sided board, 10-camera ring): rotation ≤ 0.05°, centre ≤ 0.5 mm")
    print("goals (10 cameras): rotation ≤ 0.02°, centre ≤ 0.5 mm, focal ≤ 0.1 %, RMS ≤ 0.3 px, "
          "detection + BA ≤ 60 s on 2 cores; rotation errors after the rigid alignment of centres and axes "
          "(the stricter column), the next column fits the world rotation to the orientations alone")
    s = real_stereo(Path(args.shared))
    print("\nreal: OpenCV stereo chessboard set (13 pairs, 9×6 corners, square units)")
    if "note" in s:
        print(s["note"])
        return
    print("| quantity | measured | reference | within |")
    print("|---|---:|---:|---|")
    print(f"| left fx (px) | {s['left_fx']:.2f} | 536.07 | {100 * abs(s['left_fx'] / 536.07 - 1):.2f} % (goal 1 %) |")
    print(f"| left cx, cy (px) | {s['left_cx']:.2f}, {s['left_cy']:.2f} | 342.37, 235.53 | |")
    print(f"| left RMS, intrinsics only (px) | {s['intrinsics_rms_left']:.3f} | 0.41 | goal ≤ 0.45 |")
    print(f"| stereo rig RMS after BA (px) | {s['rig_rms']:.3f} | 0.45 | goal ≤ 0.45 |")
    print(f"| baseline (squares) | {s['baseline']:.4f} | 3.344 (file: {s['baseline_ref']:.4f}) "
          f"| {100 * abs(s['baseline'] / 3.344 - 1):.2f} % (goal 1 %) |")
    print(f"| T (squares) | {np.round(s['T'], 3).tolist()} | [-3.344, 0.042, 0.053] | |")
    print(f"| time detect + calibrate (s) | {s['seconds']:.1f} | | |")


if __name__ == "__main__":
    main()
