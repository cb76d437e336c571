"""``hmdo hand``: 2D keypoint detection, shape personalisation and multi-view hand tracking (§4.1).

Commands: ``detect`` (from :mod:`hmdo_geom.hand.detect_cli`, when importable), ``personalise`` and
``track``. Bad input (missing files, a rig/keypoint camera mismatch, malformed JSON) gives one line on
stderr and exit status 2 (:func:`hmdo_geom.cli.main`).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("hmdo.hand")

EXAMPLES = ["hmdo hand detect session/ --backend simulated --out session/kp2d.json",
            "hmdo hand personalise session/ --rig rig.json --keypoints session/kp2d.json --frames 0:30 "
            "--out subject.json",
            "hmdo hand track session/ --rig rig.json --keypoints session/kp2d.json --out seq/ --shape subject.json "
            "--hand-model hand_model.npz"]


def register(groups: argparse._SubParsersAction) -> None:
    """Add the ``hmdo hand`` group."""
    from hmdo_geom.cli import add_command, add_group
    from hmdo_geom.hand.fit import FitOptions
    from hmdo_geom.hand.personalise import PersonaliseOptions
    from hmdo_geom.hand.track import TrackOptions

    sub = add_group(groups, "hand", help="hand keypoints, shape personalisation and multi-view tracking (§4.1)",
                    description="2D hand keypoints per view, confidence-weighted triangulation (Eq. 1), hand fit "
                                "(Eq. 2-3), One-Euro smoothing and LBS meshes (Eq. 4).", examples=EXAMPLES)
    try:
        from hmdo_geom.hand.detect_cli import register_detect
    except ImportError as exc:  # the detector CLI is optional; tracking works from any kp2d.json
        log.debug("hmdo hand detect unavailable: %s", exc)
    else:
        register_detect(sub)

    p = add_command(sub, "track", cmd_track, help="track hands: triangulate, fit, smooth, skin; writes SEQ/hand/",
                    example=EXAMPLES[2])
    _common(p)
    p.add_argument("--out", required=True, type=Path, help="sequence folder SEQ (frames already written are kept)")
    p.add_argument("--shape", type=Path, help="personalised shape (subject.json from `hmdo hand personalise`)")
    p.add_argument("--no-smooth", action="store_true", help="skip the One-Euro filter (raw per-frame fits)")
    p.add_argument("--min-views", type=int, default=TrackOptions().min_views,
                   help="a hand seen by fewer views is flagged hidden")
    p.add_argument("--noise-px", type=float, default=FitOptions().sigma_px,
                   help="2D detector noise σ, pixels of the keypoint images (fit weights, RANSAC threshold 4σ "
                        "or 1%% of the image diagonal, whichever is larger)")
    p.add_argument("--no-meshes", action="store_true", help="write track.json only (no PLY per frame)")
    from hmdo_geom.hand.keypoint_definition import DEFINITIONS

    p.add_argument("--keypoint-definition", choices=("auto", *DEFINITIONS), default=TrackOptions().keypoint_definition,
                   help="what the detections' keypoints are: auto (from kp2d.json's backend and model: MediaPipe's and "
                        "the honest simulated detector's are mediapipe), model (the hand model's keypoints) or "
                        "mediapipe (the model's keypoints plus MediaPipe's fitted offsets)")

    p = add_command(sub, "personalise", cmd_personalise,
                    help="estimate the subject's hand shape (bone lengths, scale) from frames of a calibration motion",
                    example=EXAMPLES[1])
    _common(p)
    p.add_argument("--out", required=True, type=Path, help="shape file to write (.json)")
    p.add_argument("--max-frames", type=int, default=PersonaliseOptions().max_frames,
                   help="frames used, evenly spread over --frames")


def _common(p: argparse.ArgumentParser) -> None:
    from hmdo_geom.cli import add_deprecated_alias, add_frames_argument
    from hmdo_geom.hand.fit import FitOptions

    p.add_argument("session", type=Path, help="session folder (manifest.json gives the frame rate)")
    p.add_argument("--rig", required=True, type=Path, help="rig.json at the keypoint images' scale")
    p.add_argument("--keypoints", type=Path, help="kp2d.json (default: SESSION/kp2d.json)")
    p.add_argument("--side", choices=("right", "left"), help="hand to use (default: every hand in the keypoints; "
                   "personalise: right)")
    add_frames_argument(p)
    p.add_argument("--hand-model", type=Path, help="hand model .npz (HandModel.save); default: the open hand model")
    add_deprecated_alias(p, "--model", "--hand-model", dest="hand_model", type=Path)
    p.add_argument("--min-confidence", type=float, default=FitOptions().min_confidence,
                   help="2D confidence threshold (Eq. 1)")
    p.add_argument("--fps", type=float, help="frame rate, Hz (default: the session manifest's, else 110)")


def select_frames(spec: str | None, available: np.ndarray) -> list[int] | None:
    """Frames of ``available`` in ``--frames a:b`` (:func:`hmdo_geom.frame_range.parse_frames`); None for all.

    Raises ValueError when none remains.
    """
    from hmdo_geom.frame_range import parse_frames

    r = parse_frames(spec)
    return None if r is None else r.select(available)


def _inputs(args):
    """Rig, keypoints ordered as the rig, frame selection, fps, model and file paths of a command."""
    from hmdo_geom.fileio import read_json
    from hmdo_geom.hand.kp2d import read_kp2d
    from hmdo_geom.rig import load_rig

    session = args.session
    if not session.is_dir():
        raise FileNotFoundError(f"{session}: no such session folder")
    rig = load_rig(args.rig)
    kp_path = args.keypoints if args.keypoints is not None else session / "kp2d.json"
    if not kp_path.is_file():
        raise FileNotFoundError(f"{kp_path}: no such keypoint file (make one with `hmdo hand detect`)")
    kp = read_kp2d(kp_path, camera_names=rig.names)
    _check_image_scale(session, rig)
    frames = select_frames(args.frames, kp.frames)
    fps = args.fps
    if fps is None:
        fps = 110.0
        mpath = session / "manifest.json"
        if mpath.is_file():
            doc = read_json(mpath)
            if isinstance(doc, dict) and isinstance(doc.get("fps"), (int, float)) and doc["fps"] > 0:
                fps = float(doc["fps"])
    if not fps > 0:
        raise ValueError(f"--fps: expected a positive rate, got {fps}")
    if args.hand_model is not None:
        from hmdo_geom.hand.model import HandModel

        model = HandModel.load(args.hand_model)
    else:
        model = None
    return rig, kp, kp_path, frames, fps, model


def _check_image_scale(session: Path, rig) -> None:
    """A rig at another resolution than the session's images (e.g. full-size rig, scaled images) → ValueError."""
    import cv2

    cam = rig.cameras[0]
    folder = session / "cams" / cam.name
    if not folder.is_dir():
        return
    imgs = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not imgs:
        return
    img = cv2.imread(str(imgs[0]), cv2.IMREAD_UNCHANGED)
    if img is None:
        return
    wh = (img.shape[1], img.shape[0])
    if tuple(wh) != tuple(cam.size_wh):
        raise ValueError(f"{imgs[0]}: image size {wh[0]}x{wh[1]} differs from rig camera {cam.name!r} size_wh "
                         f"{cam.size_wh[0]}x{cam.size_wh[1]}: give the rig at the keypoint images' scale "
                         f"(e.g. SESSION/truth/rig.json)")


def cmd_track(args: argparse.Namespace) -> int:

    from tqdm import tqdm

    from hmdo_geom.dataset import provenance
    from hmdo_geom.hand.fit import FitOptions
    from hmdo_geom.hand.personalise import load_shape
    from hmdo_geom.hand.track import TrackOptions, track_hands
    from hmdo_geom.hand.triangulate import TriangulationOptions

    t0 = time.perf_counter()
    rig, kp, kp_path, frames, fps, model = _inputs(args)
    sides = [args.side] if args.side else list(kp.hands)
    if not sides:
        raise ValueError(f"{kp_path}: hands: no hand detected in any frame")
    for s in sides:
        kp.hand_index(s)
    shapes = {}
    if args.shape is not None:
        shape, side = load_shape(args.shape)
        if side is not None and len(sides) == 1 and side != sides[0]:
            raise ValueError(f"{args.shape}: side: the shape is of a {side} hand, tracking the {sides[0]} hand")
        for s in sides:
            if side is None or side == s:
                shapes[s] = shape
    if not args.noise_px > 0:
        raise ValueError(f"--noise-px: expected a positive pixel std, got {args.noise_px}")
    diag = min(float(np.hypot(*c.size_wh)) for c in rig)
    tri_opts = TriangulationOptions(min_confidence=args.min_confidence, ransac=True,
                                    inlier_threshold_px=max(4.0 * args.noise_px, 0.01 * diag))
    opts = TrackOptions(triangulation=tri_opts, fit=FitOptions(min_confidence=args.min_confidence,
                                                                sigma_px=args.noise_px), smooth=not args.no_smooth,
                        min_views=args.min_views, write_meshes=not args.no_meshes,
                        keypoint_definition=args.keypoint_definition)
    inputs = [args.rig, kp_path] + ([args.shape] if args.shape is not None else [])
    prov = provenance("hmdo hand track", config={"session": str(args.session), "sides": sides, "frames": args.frames,
                                                 "fps": fps, "smooth": not args.no_smooth, "noise_px": args.noise_px,
                                                 "min_confidence": args.min_confidence, "min_views": args.min_views,
                                                 "keypoint_definition": args.keypoint_definition},
                      inputs=inputs)
    n = (len(frames) if frames is not None else kp.n_frames) * len(sides)
    with tqdm(total=n, desc="hand track", unit="frame", disable=n < 2) as bar:
        res = track_hands(list(rig), kp, args.out, model=model, shapes=shapes, sides=sides, frames=frames, fps=fps,
                          options=opts, provenance=prov, progress=lambda d, _n: bar.update(d - bar.n))
    for s, h in res.hands.items():
        flagged = {k: v for k, v in h["flags"].items() if v}
        log.info("%s hand: %d frames, %d tracked, %d held, %d skipped (%d kept from a previous run)%s",
                 s, h["frames"], h["tracked"], h["held"], h["skipped"], h["resumed"],
                 f"; flags {flagged}" if flagged else "")
    log.info("wrote %s and %s (%.1f s)", res.track_path, res.report_path, time.perf_counter() - t0)
    return 0


def cmd_personalise(args: argparse.Namespace) -> int:
    from hmdo_geom.dataset import provenance
    from hmdo_geom.hand.fit import FitOptions
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.hand.personalise import PersonaliseOptions, personalise_shape, save_shape
    from hmdo_geom.hand.triangulate import TriangulationOptions, triangulate

    t0 = time.perf_counter()
    rig, kp, kp_path, frames, fps, model = _inputs(args)
    side = args.side or ("right" if "right" in kp.hands else (kp.hands[0] if kp.hands else "right"))
    hi = kp.hand_index(side)
    if args.max_frames < 1:
        raise ValueError(f"--max-frames: expected at least 1, got {args.max_frames}")
    sel = kp if frames is None else kp.for_frames(frames)
    cams = list(rig)
    tri = triangulate(cams, sel.points[:, :, hi], sel.confidence[:, :, hi],
                      TriangulationOptions(min_confidence=args.min_confidence, ransac=True))
    data = [(cams, sel.points[f, :, hi], sel.confidence[f, :, hi], tri.points[f]) for f in range(sel.n_frames)
            if int(tri.ok[f].sum()) >= 8]
    if not data:
        raise ValueError(f"{kp_path}: no frame in {args.frames or 'the file'} has 8 triangulated {side} keypoints")
    base = model if model is not None else HandModel.build("right")
    base = base if base.side == side else base.mirrored()
    opts = PersonaliseOptions(fit=FitOptions(min_confidence=args.min_confidence), max_frames=args.max_frames)
    res = personalise_shape(base, data, opts)
    if not res.converged and not res.frames_used:
        raise ValueError(f"{kp_path}: shape personalisation failed: {res.reason}")
    prov = provenance("hmdo hand personalise", config={"session": str(args.session), "side": side,
                                                       "frames": args.frames, "max_frames": args.max_frames},
                      inputs=[args.rig, kp_path])
    save_shape(args.out, res, side=side, provenance=prov, options=opts)
    log.info("wrote %s: %s hand, scale %.3f, bone scales %.3f..%.3f from %d frames; reprojection %.2f -> %.2f px "
             "(%.1f s)", args.out, side, res.shape[0], res.shape[1:].min(), res.shape[1:].max(), len(res.frames_used),
             res.reprojection_px_initial, res.reprojection_px, time.perf_counter() - t0)
    return 0
