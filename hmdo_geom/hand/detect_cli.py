"""``hmdo hand detect``: 2D hand keypoints of a session from one backend, written as ``kp2d.json``.

The ``hand`` group itself is made in :mod:`hmdo_geom.hand.cli`, which calls :func:`register_detect`.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import asdict
from pathlib import Path

log = logging.getLogger("hmdo.hand")

#: a session's own calibrated rig, looked for when ``--rig`` is not given
RIG_FILE = "rig.json"

EXAMPLE = ("hmdo hand detect session/ --backend mediapipe --out session/kp2d.json\n"
           "  hmdo hand detect session/ --backend mediapipe --rig session/truth/rig.json --out kp2d.json\n"
           "  hmdo hand detect session/ --backend mediapipe --no-search --no-multiview --out kp2d.json\n"
           "  hmdo hand detect session/ --backend file --source openpose_out/ --format openpose --out kp2d.json\n"
           "  hmdo hand detect session/ --backend simulated --noise-px 3 --outlier-rate 0.1 --seed 1 --out kp2d.json")


def register_detect(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``detect`` to the ``hmdo hand`` subparsers ``sub``; returns its parser."""
    from hmdo_geom.cli import add_command

    p = add_command(sub, "detect", cmd_detect,
                    help="2D hand keypoints of every camera and frame of a session (mediapipe, file import or "
                         "the synthetic world's simulated detector) → kp2d.json",
                    example=EXAMPLE)
    p.add_argument("session", type=Path, help="session folder (cams/<camera>/<frame>.png, manifest.json)")
    plugins = _detector_plugins()
    p.add_argument("--backend", required=True, choices=("mediapipe", "file", *plugins))
    p.add_argument("--out", required=True, type=Path, help="kp2d.json to write (atomically)")
    g = p.add_argument_group("file backend")
    g.add_argument("--source", type=Path, help="keypoints made elsewhere: an OpenPose/MMPose folder or a kp2d.json")
    g.add_argument("--format", choices=("openpose", "mmpose", "kp2d"),
                   help="format of --source; guessed when absent (a file: kp2d; OpenPose files: openpose; else mmpose)")
    g.add_argument("--hand", choices=("right", "left"), default="right",
                   help="side of 21-point MMPose hands that carry none")
    g.add_argument("--order", choices=("project", "rhd", "interhand"), default="project",
                   help="keypoint order of 21-point MMPose files that name no keypoints")
    g.add_argument("--first-frame-id", type=int, default=1, help="MMPose video results: frame_id of frame 0")
    g = p.add_argument_group("mediapipe backend")
    g.add_argument("--max-hands", type=int, default=2, help="hands per image at most")
    g.add_argument("--min-detection-confidence", type=float, default=0.5, help="palm detector threshold")
    g.add_argument("--model-complexity", type=int, choices=(0, 1), default=1, help="landmark model: 0 lite, 1 full")
    g.add_argument("--mirrored", action="store_true", help="the images are mirrored (selfie view)")
    g.add_argument("--duplicates", choices=("drop", "relabel"), default="drop",
                   help="a side found twice in one image: drop the weaker, or give it the other side")
    g.add_argument("--search", action=argparse.BooleanOptionalAction, default=True,
                   help="search crops, rotations and mirror images where the plain detection finds no hand or a "
                        "low-score one (hmdo_geom.hand.detect.search); --no-search: plain MediaPipe")
    g.add_argument("--rig", type=Path,
                   help=f"rig.json at the images' scale, for --multiview ('{{session}}' in the path: the session "
                        f"folder, e.g. '{{session}}/truth/rig.json'; default SESSION/{RIG_FILE} when it exists)")
    g.add_argument("--multiview", action=argparse.BooleanOptionalAction, default=None,
                   help="with a calibrated rig: tracking crops, multi-view bootstrapping, sides and confidences "
                        "from 3D (hmdo_geom.hand.detect.multiview); default on when the session has a rig")
    for name in plugins:  # each plug-in detector's own flags, in its own group
        plugins[name].add_arguments(p.add_argument_group(plugins[name].title))
    return p


def _detector_plugins() -> dict:
    """The installed plug-in detectors by name (:data:`hmdo_geom.plugins.KEYPOINT_DETECTORS`)."""
    from hmdo_geom.plugins import KEYPOINT_DETECTORS, load_plugin, plugin_names

    return {name: load_plugin(KEYPOINT_DETECTORS, name) for name in plugin_names(KEYPOINT_DETECTORS)}


def _bar(total_desc: str, unit: str = "img"):
    from tqdm import tqdm

    bar = tqdm(desc=total_desc, unit=unit, leave=False, disable=not log.isEnabledFor(logging.INFO))

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    return bar, progress


def _rig_for(args: argparse.Namespace, session) -> Path | None:
    """The rig file of ``--rig`` ('{session}' replaced), else ``SESSION/rig.json`` when it exists, else None."""
    if args.rig is not None:
        path = Path(str(args.rig).replace("{session}", str(session.root)))
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such rig file (--rig)")
        return path
    own = session.root / RIG_FILE
    return own if own.is_file() else None


def _detect_mediapipe(args: argparse.Namespace, session):
    """``(Keypoints2D, config, rig path or None)`` of ``--backend mediapipe`` (plain, search or multi-view)."""
    from hmdo_geom.hand.detect.base import detect_images
    from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend, MediaPipeOptions
    from hmdo_geom.hand.detect.search import SearchingBackend, SearchOptions

    rig_path = _rig_for(args, session)
    multiview = rig_path is not None if args.multiview is None else args.multiview
    if multiview and rig_path is None:
        raise ValueError(f"--multiview: needs a calibrated rig: give --rig PATH (or put {RIG_FILE} in "
                         f"{session.root})")
    opts = MediaPipeOptions(max_num_hands=args.max_hands, model_complexity=args.model_complexity,
                            min_detection_confidence=args.min_detection_confidence, mirrored=args.mirrored,
                            duplicates=args.duplicates)
    search = SearchOptions() if args.search else SearchOptions(max_tries=0)
    try:
        backend = MediaPipeBackend(opts)
    except ImportError as exc:
        raise ValueError(str(exc)) from None
    bar, progress = _bar("mediapipe multiview" if multiview else "mediapipe", "frame" if multiview else "img")
    with backend, bar:
        config = {**backend.config(), "search": asdict(search) if args.search else False, "multiview": multiview}
        if multiview:
            from hmdo_geom.hand.detect.multiview import MultiviewOptions, detect_session_multiview
            from hmdo_geom.rig import load_rig

            mv = MultiviewOptions(search=search)
            config["rig"] = str(rig_path)
            config["multiview_options"] = {k: v for k, v in asdict(mv).items() if k != "search"}
            kp = detect_session_multiview(session, load_rig(rig_path), mv, progress=progress, backend=backend)
        else:
            det = SearchingBackend(backend, search) if args.search else backend
            kp = detect_images(det, session, policy=opts.duplicates, progress=progress)
    return kp, config, (rig_path if multiview else None)


def cmd_detect(args: argparse.Namespace) -> int:
    from hmdo_geom.dataset import provenance, read_session
    from hmdo_geom.hand.kp2d import write_kp2d

    t0 = time.perf_counter()
    session = read_session(args.session)
    inputs: list[Path] = []
    if args.backend != "file" and (args.source is not None or args.format is not None):
        raise ValueError(f"--source/--format: only for --backend file, got --backend {args.backend}")
    if args.backend != "mediapipe" and (args.rig is not None or args.multiview):
        raise ValueError(f"--rig/--multiview: only for --backend mediapipe, got --backend {args.backend}")
    if args.backend == "file":
        from hmdo_geom.hand.detect import detect_session
        from hmdo_geom.hand.detect.file_backend import FileImportOptions

        if args.source is None:
            raise ValueError("--source: required with --backend file (an OpenPose/MMPose folder or a kp2d.json)")
        if not args.source.exists():
            raise FileNotFoundError(f"{args.source}: no such keypoint file or folder (--source)")
        opts = FileImportOptions(source=args.source, format=args.format, hand=args.hand, order=args.order,
                                 first_frame_id=args.first_frame_id)
        kp = detect_session(session.root, backend="file", options=opts)
        config = {k: str(v) if v is not None else None for k, v in asdict(opts).items()}
        if args.source.is_file():
            inputs.append(args.source)
        seed = None
    elif args.backend == "mediapipe":
        kp, config, rig_path = _detect_mediapipe(args, session)
        if rig_path is not None:
            inputs.append(rig_path)
        seed = None
    else:
        from hmdo_geom.plugins import KEYPOINT_DETECTORS, load_plugin

        detector = load_plugin(KEYPOINT_DETECTORS, args.backend)
        opts, seed = detector.from_args(args)
        if detector.needs_truth and not session.has_truth:
            raise ValueError(f"{session.root}: --backend {args.backend} needs a synthetic session with truth/")
        bar, progress = _bar(args.backend, "frame")
        with bar:
            kp = detector.detect(session.root, opts, seed, progress=progress)
        config = detector.config(opts)
    kp = kp.for_cameras(session.camera_names)  # the session's order; ValueError on a camera mismatch
    prov = provenance("hmdo hand detect", config={"backend": args.backend, **config}, seed=seed, inputs=inputs)
    prov["session"] = str(session.root)
    write_kp2d(args.out, kp, provenance=prov)
    found = kp.valid.any(axis=-1)
    log.info("wrote %s: %s, %d frames × %d cameras, hands %s; a hand found in %.0f%% of the views, mean "
             "confidence %.2f of the valid keypoints (%.1f s)", args.out, kp.backend, kp.n_frames, kp.n_views,
             list(kp.hands), 100 * float(found.mean()) if found.size else 0.0,
             float(kp.confidence[kp.valid].mean()) if kp.valid.any() else 0.0, time.perf_counter() - t0)
    if not kp.hands or not found.any():
        log.warning("%s: no hand was detected in any view", args.out)
    return 0
