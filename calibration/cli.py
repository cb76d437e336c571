"""``hmdo calib …``: board, charuco, intrinsics, sfm, check, convert."""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

log = logging.getLogger("hmdo.calib")

#: The board ``hmdo calib board`` prints by default: ChArUco 7×5 squares of 50 mm with 35 mm markers.
DEFAULT_BOARD_SQUARES_XY = (7, 5)
DEFAULT_SQUARE_M = 0.05
DEFAULT_MARKER_M = 0.035


def register(groups: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_group

    sub = add_group(groups, "calib", help="calibrate a camera rig (ChArUco/chessboard or features)",
                    description="Calibrate a multi-camera rig: board detection, intrinsics, extrinsics, one "
                                      "global rig bundle adjustment; diagnostics and format conversion.",
                    examples=[
                        "hmdo calib board --out board.png --board-json board.json",
                        "hmdo calib charuco session --board board.json --out rig.json --threads 2",
                    ])
    _register_board(sub)
    _register_board_calibrations(sub)
    _register_check(sub)
    _register_convert(sub)
    _register_sfm(sub)


def _register_board(sub: argparse._SubParsersAction) -> None:
    import inspect

    from calibration.boards import Board, printable_board
    from hmdo_geom.cli import add_command, add_deprecated_alias

    p = add_command(sub, "board", cmd_board, help="write a printable board PNG (size printed on it) and its board.json "
                                                  "(a two-sided board: the mirrored back page too, OUT_back.png)",
                    example="hmdo calib board --squares 7 5 --square-m 0.05 --marker-m 0.035 --dpi 300 "
                            "--two-sided --thickness-m 0.003 --out board.png --board-json board.json")
    p.add_argument("--out", required=True, type=Path, help="PNG to write (the front face; a two-sided board's back "
                                                           "page goes beside it as <stem>_back.png)")
    p.add_argument("--board-json", type=Path, help="board.json to write beside it")
    add_deprecated_alias(p, "--json", "--board-json", dest="board_json", type=Path)
    p.add_argument("--type", default=str(Board().type), choices=("charuco", "chessboard"))
    p.add_argument("--squares", type=int, nargs=2, default=DEFAULT_BOARD_SQUARES_XY, metavar=("COLS", "ROWS"))
    p.add_argument("--square-m", type=float, default=DEFAULT_SQUARE_M, help="square size, metres")
    add_deprecated_alias(p, "--square", "--square-m", dest="square_m", type=float)
    p.add_argument("--marker-m", type=float, default=DEFAULT_MARKER_M, help="marker size, metres (ChArUco)")
    add_deprecated_alias(p, "--marker", "--marker-m", dest="marker_m", type=float)
    p.add_argument("--dictionary", default=Board().dictionary)
    p.add_argument("--legacy", action="store_true", help="OpenCV < 4.6 ChArUco layout")
    p.add_argument("--two-sided", action="store_true",
                   help="ChArUco printed on both sides: the back page is the front mirrored, glued straight behind it "
                        "(cameras facing the board's back see it too)")
    p.add_argument("--thickness-m", type=float, default=Board().thickness,
                   help="two-sided board: distance between the front and back prints, metres")
    p.add_argument("--dpi", type=float, default=inspect.signature(printable_board).parameters["dpi"].default)


def _add_threads(p: argparse.ArgumentParser) -> None:
    """``--threads N``: board-detection threads (``--workers``, the old spelling, kept as a hidden alias)."""
    from calibration.detect import DetectOptions
    from hmdo_geom.cli import add_deprecated_alias

    p.add_argument("--threads", type=int, default=DetectOptions().workers, help="board-detection threads")
    add_deprecated_alias(p, "--workers", "--threads", dest="threads", type=int)


def _register_board_calibrations(sub: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command

    for name, func, helptext, example in (
            ("charuco", cmd_charuco, "calibrate a synchronised rig from board views (ChArUco or chessboard)",
             "hmdo calib charuco session --board session/board.json --out calib/rig.json"),
            ("intrinsics", cmd_intrinsics, "intrinsics only, each camera from its own board pictures (extrinsics "
                                           "marked unknown)",
             "hmdo calib intrinsics pictures/ --board board.json --out rig.json")):
        p = add_command(sub, name, func, help=helptext, example=example)
        p.add_argument("session", type=Path, help="capture session (or a folder of images per camera)")
        p.add_argument("--board", required=True, type=Path, help="board.json")
        p.add_argument("--out", required=True, type=Path, help="rig.json to write (report and coverage beside it)")
        _add_threads(p)
        p.add_argument("--fix-k3", action="store_true", help="keep k3 = 0")
        if name == "charuco":
            p.add_argument("--ba", default="pycolmap", choices=("pycolmap", "scipy"),
                           help="global bundle adjustment: pycolmap's (Ceres; OPENCV cameras, k3 = 0) or ours "
                                "(scipy Levenberg–Marquardt; k3 refined unless --fix-k3)")
            p.add_argument("--also-session", type=Path, action="append", default=[], metavar="DIR",
                           help="another board session of the same rig, bundle-adjusted with SESSION (repeatable): "
                                "e.g. a take with the board tilted to face each camera, which pins the principal "
                                "points an upright two-sided ring leaves loose (docs/calibration.md)")
            p.add_argument("--initial", type=Path, help="rig.json whose intrinsics to start from")
            p.add_argument("--fix-intrinsics", action="store_true", help="keep the --initial intrinsics fixed")
            p.add_argument("--easymocap", type=Path, help="also write intri.yml/extri.yml into this folder")
            p.add_argument("--colmap", type=Path, help="also write a COLMAP text model into this folder")
            p.add_argument("--repeatability", type=int, default=0, metavar="N",
                           help="recalibrate on N random 70 %% subsets of the frames; report each parameter's std")
            p.add_argument("--world-frame", type=int, metavar="K",
                           help="frame K shows the board lying flat on the table, face up, centred on the table's "
                                "centre, columns along x: it defines the world (origin at the board centre, +z up; "
                                "calibration/world.py). Default: the best-connected camera's frame")


def _register_check(sub: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_deprecated_alias

    p = add_command(sub, "check", cmd_check, help="check a rig against a board session (rig held fixed): "
                                                  "reprojection per camera/frame, metric lengths",
                    example="hmdo calib check rig.json session --board session/board.json --truth-rig "
                            "session/truth/rig.json --threads 2")
    p.add_argument("rig", type=Path)
    p.add_argument("session", type=Path)
    p.add_argument("--board", type=Path, help="board.json (default: SESSION/board.json)")
    p.add_argument("--out", type=Path, help="report JSON to write")
    _add_threads(p)
    p.add_argument("--truth-rig", type=Path, help="a true rig.json (synthetic sessions): compare, exit 1 when a "
                                                  "tolerance is exceeded")
    add_deprecated_alias(p, "--truth", "--truth-rig", dest="truth_rig", type=Path)
    p.add_argument("--max-rotation-deg", type=float, default=0.02)
    p.add_argument("--max-center-mm", type=float, default=0.5)
    p.add_argument("--max-focal-pct", type=float, default=0.1)
    p.add_argument("--max-rms-px", type=float, default=0.3)


def _register_convert(sub: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command

    p = add_command(sub, "convert", cmd_convert, help="convert rig.json ↔ EasyMocap intri/extri.yml ↔ COLMAP text",
                    example="hmdo calib convert rig.json --to easymocap --out easymocap/")
    p.add_argument("source", type=Path, help="rig.json, a folder with intri.yml + extri.yml, or a COLMAP text folder")
    p.add_argument("--to", required=True, choices=("rig", "easymocap", "colmap"))
    p.add_argument("--out", required=True, type=Path, help="rig.json (--to rig) or a folder")


def _register_sfm(sub: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_deprecated_alias, add_frames_argument

    p = add_command(sub, "sfm", cmd_sfm, help="calibrate a rig from features (pycolmap SIFT + mapping, rig "
                                              "configuration applied), metric from a distance or a board",
                    example="hmdo calib sfm session --out rig.json --intrinsics intrinsics.json "
                            "--known-distance-m cam_00 cam_01 0.52")
    p.add_argument("session", type=Path, help="synchronised capture session (manifest.json)")
    p.add_argument("--out", required=True, type=Path, help="rig.json to write")
    p.add_argument("--work", type=Path, help="COLMAP working folder (default: beside --out)")
    p.add_argument("--intrinsics", type=Path, help="rig.json with known intrinsics (kept fixed)")
    p.add_argument("--known-distance-m", nargs=3, metavar=("CAM_A", "CAM_B", "METRES"),
                   help="metric scale: the distance between two camera centres, metres")
    add_deprecated_alias(p, "--known-distance", "--known-distance-m", dest="known_distance_m", nargs=3)
    p.add_argument("--board-session", type=Path, help="a board session of the same rig for the metric scale")
    p.add_argument("--board", type=Path, help="board.json for --board-session (default: its board.json)")
    add_frames_argument(p, help="frames a:b to use (b excluded; either end may be omitted; default all); a bare N, "
                           "the earlier 'first N frames', is read as :N with a deprecation warning")


def _board(path: Path | None, session: Path):
    from calibration.boards import load_board

    return load_board(path if path is not None else session / "board.json")


def _detect(session_root: Path, board, threads: int):
    from tqdm import tqdm

    from calibration.detect import DetectOptions, detect_session
    from hmdo_geom.dataset import read_session

    session = read_session(session_root)
    with tqdm(desc="detect", unit="image", disable=None) as bar:
        def prog(done, total):
            bar.total = total
            bar.update(done - bar.n)
        dets = detect_session(session, board, options=DetectOptions(workers=threads), progress=prog)
    n_ok = sum(len(dets.usable(c)) for c in dets.cameras)
    n_all = sum(len(v) for v in dets.views.values())
    if n_ok == 0:
        raise ValueError(f"{session_root}: the board ({board.type} {board.squares_xy[0]}×{board.squares_xy[1]}"
                         f"{', ' + board.dictionary if board.type == 'charuco' else ''}) was found in none of "
                         f"{n_all} images: check the board definition")
    return session, dets


def _merge_also(dets, roots: list[Path], board, threads: int):
    """``dets`` with the detections of the ``--also-session`` folders appended (frames after SESSION's own)."""
    from calibration.detect import merge_detections

    if not roots:
        return dets
    more = []
    for root in roots:
        extra, d = _detect(root, board, threads)
        if extra.manifest is None:
            raise ValueError(f"{root}: --also-session: no manifest.json (a synchronised board session is expected)")
        more.append(d)
    try:
        merged = merge_detections(dets, *more)
    except ValueError as exc:
        raise ValueError(f"--also-session: {exc}") from None
    log.info("%d more session(s) merged: %d board views in all", len(roots),
             sum(len(dets_c) for dets_c in merged.views.values()))
    return merged


def _write_outputs(out: Path, rig, report: dict, dets, board, args, session_root: Path) -> None:
    from calibration.diagnostics import coverage_image
    from hmdo_geom.dataset import provenance
    from hmdo_geom.fileio import write_json, write_png
    from hmdo_geom.rig import Rig, save_rig

    cfg = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "func"}
    prov = provenance(f"hmdo calib {args.command}", config=cfg,
                      inputs=[p for p in (args.board, session_root / "manifest.json") if p and Path(p).is_file()])
    rig = Rig(cameras=rig.cameras, name=rig.name, metadata={**rig.metadata, "provenance": prov,
                                                            "calibration": {"rms_px": report.get("rms_px")}})
    save_rig(out, rig)
    write_json(out.with_name(out.stem + "_report.json"), {**report, "provenance": prov,
                                                          "images": dets.records(), "board": board.to_dict()})
    for c in dets.cameras:
        write_png(out.parent / "coverage" / f"{c}.png", coverage_image(dets.usable(c), dets.size_wh[c]))


def cmd_board(args: argparse.Namespace) -> int:
    from calibration.boards import Board, BoardFace, printable_board, save_board
    from hmdo_geom.fileio import write_png

    kw = {"marker_size": args.marker_m, "dictionary": args.dictionary, "legacy_pattern": args.legacy} \
        if args.type == "charuco" else {"marker_size": 0.0}
    board = Board(type=args.type, squares_xy=tuple(args.squares), square_size=args.square_m, two_sided=args.two_sided,
                  thickness=args.thickness_m, **kw)
    w, h = board.size_m
    for face in board.faces:
        out = args.out if face is BoardFace.FRONT else args.out.with_name(f"{args.out.stem}_back{args.out.suffix}")
        img = printable_board(board, dpi=args.dpi, face=face)
        write_png(out, img)
        log.info("wrote %s (%s face): %d×%d px at %g dpi (%.0f×%.0f mm board)", out, face, img.shape[1],
                 img.shape[0], args.dpi, 1000 * w, 1000 * h)
    if args.board_json:
        save_board(args.board_json, board)
    return 0


def cmd_charuco(args: argparse.Namespace) -> int:
    from calibration.bundle import BundleBackend, BundleOptions, calibrate_rig
    from calibration.convert import write_colmap_text, write_easymocap
    from calibration.diagnostics import covisibility_report, metric_check, reprojection_report
    from calibration.intrinsics import IntrinsicsOptions
    from hmdo_geom.rig import load_rig

    board = _board(args.board, args.session)
    session, dets = _detect(args.session, board, args.threads)
    if session.manifest is None:
        raise ValueError(f"{args.session}: no manifest.json: an unsynchronised session gives intrinsics only "
                         f"(use `hmdo calib intrinsics`)")
    dets = _merge_also(dets, args.also_session, board, args.threads)
    initial = load_rig(args.initial) if args.initial else None
    if args.fix_intrinsics and initial is None:
        raise ValueError("--fix-intrinsics: needs --initial rig.json")
    bo = BundleOptions(backend=BundleBackend(args.ba), refine_intrinsics=not args.fix_intrinsics, fix_k3=args.fix_k3)
    cal = calibrate_rig(dets, board, intrinsics_options=IntrinsicsOptions(fix_k3=args.fix_k3 or args.ba == "pycolmap"),
                        bundle_options=bo, initial=initial, rig_name=session.manifest.rig_name)
    if not cal.ok:
        raise ValueError(cal.reason)
    if args.world_frame is not None:
        from calibration.world import rig_in_world, world_from_ground_board

        pose = cal.bundle.rig_from_board.get(args.world_frame)
        if pose is None:
            raise ValueError(f"{args.session}: --world-frame {args.world_frame}: no camera has a usable board view in "
                             f"that frame (frames with a board pose: {sorted(cal.bundle.rig_from_board)[:10]}…)")
        cal = replace(cal, rig=rig_in_world(cal.rig, pose, world_from_ground_board(board)))
        log.info("world frame: the ground board of frame %d", args.world_frame)
    names = dets.cameras
    report = {**reprojection_report(cal.bundle, names),
              "covisibility": covisibility_report(cal.extrinsics.covisibility, names),
              "metric_check": metric_check(cal.bundle, board),
              "intrinsics_only_rms_px": {n: r.rms_px for n, r in cal.intrinsics.items()},
              "bundle": {"message": cal.bundle.message, **cal.bundle.metadata}}
    if args.repeatability:
        from calibration.diagnostics import repeatability

        report["repeatability"] = repeatability(dets, board, n_resamples=args.repeatability, initial=initial,
                                                bundle_options=bo)
    _write_outputs(args.out, cal.rig, report, dets, board, args, args.session)
    if args.easymocap:
        write_easymocap(args.easymocap, cal.rig)
    if args.colmap:
        write_colmap_text(args.colmap, cal.rig)
    worst = max(report["per_camera"].items(), key=lambda kv: kv[1]["rms_px"] or 0)
    log.info("wrote %s: %d cameras, RMS %.3f px (worst %s %.3f px), metric check %s", args.out, len(cal.rig),
             cal.bundle.rms_px, worst[0], worst[1]["rms_px"] or float("nan"),
             f"{report['metric_check'].get('rms_error_mm', float('nan')):.3f} mm RMS")
    return 0


def cmd_intrinsics(args: argparse.Namespace) -> int:
    from calibration.intrinsics import IntrinsicsOptions, calibrate_intrinsics
    from hmdo_geom.rig import Rig

    board = _board(args.board, args.session)
    _, dets = _detect(args.session, board, args.threads)
    results = {n: calibrate_intrinsics(dets.usable(n), board, dets.size_wh[n], name=n,
                                       options=IntrinsicsOptions(fix_k3=args.fix_k3)) for n in dets.cameras}
    bad = [r.reason for r in results.values() if not r.ok]
    if bad:
        raise ValueError("; ".join(bad))
    rig = Rig(cameras=tuple(r.camera for r in results.values()), name=args.session.name,
              metadata={"extrinsics": "unknown"})
    report = {"rms_px": float(np.sqrt(np.mean([r.rms_px ** 2 for r in results.values()]))),
              "per_camera": {n: {"rms_px": r.rms_px, "n_views": len(r.frames), "per_view_rms_px": r.per_view_rms_px}
                             for n, r in results.items()}, "extrinsics": "unknown"}
    _write_outputs(args.out, rig, report, dets, board, args, args.session)
    log.info("wrote %s: intrinsics of %d cameras (extrinsics unknown), RMS %s", args.out, len(rig),
             ", ".join(f"{n} {r.rms_px:.3f} px" for n, r in results.items()))
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from calibration.diagnostics import check_rig, metric_check, reprojection_report
    from hmdo_geom.fileio import write_json
    from hmdo_geom.rig import load_rig

    rig = load_rig(args.rig)
    board = _board(args.board, args.session)
    _, dets = _detect(args.session, board, args.threads)
    res = check_rig(rig, dets, board)
    if res is None:
        raise ValueError(f"{args.session}: no board view usable for checking {args.rig}")
    report = {**reprojection_report(res, [n for n in dets.cameras if n in rig.names]),
              "metric_check": metric_check(res, board)}
    status = 0
    if args.truth_rig:
        from calibration.diagnostics import compare_rigs

        s = compare_rigs(rig, load_rig(args.truth_rig)).summary()
        report["against_truth"] = s
        over = [f"{k} {v:.4g} > {lim:g}" for k, v, lim in (
            ("rotation_deg", s["max_rotation_deg"], args.max_rotation_deg),
            ("center_mm", s["max_center_mm"], args.max_center_mm),
            ("focal_pct", s["max_abs_focal_pct"], args.max_focal_pct), ("rms_px", res.rms_px, args.max_rms_px))
            if v > lim]
        log.info("against %s: max rotation %.4f°, centre %.3f mm, focal %.4f %%, principal point %.2f px",
                 args.truth_rig, s["max_rotation_deg"], s["max_center_mm"], s["max_abs_focal_pct"],
                 s["max_principal_px"])
        if over:
            log.warning("out of tolerance: %s", "; ".join(over))
            status = 1
    if args.out:
        write_json(args.out, report)
    for n, d in report["per_camera"].items():
        log.info("%s: RMS %s px over %d corners in %d frames", n,
                 "n/a" if d["rms_px"] is None else f"{d['rms_px']:.3f}", d["n_observations"], d["n_frames"])
    log.info("check: RMS %.3f px; board lengths %s", res.rms_px, report["metric_check"])
    return status


def cmd_convert(args: argparse.Namespace) -> int:
    from calibration.convert import read_colmap_text, read_easymocap, write_colmap_text, write_easymocap
    from hmdo_geom.rig import load_rig, save_rig

    src = args.source
    if src.is_file() and src.suffix == ".json":
        rig = load_rig(src)
    elif (src / "intri.yml").is_file():
        rig = read_easymocap(src / "intri.yml", src / "extri.yml")
    elif (src / "cameras.txt").is_file():
        rig = read_colmap_text(src)
    else:
        raise FileNotFoundError(f"{src}: expected rig.json, a folder with intri.yml + extri.yml, or a COLMAP text "
                                f"model (cameras.txt, images.txt)")
    if args.to == "rig":
        save_rig(args.out, rig)
    elif args.to == "easymocap":
        write_easymocap(args.out, rig)
    else:
        write_colmap_text(args.out, rig)
    log.info("wrote %s (%s): %d cameras", args.out, args.to, len(rig))
    return 0


def _sfm_frames(spec: str | None, n_frames: int) -> tuple | None:
    """``--frames a:b`` within the session; a bare integer N keeps its earlier meaning, the first N frames."""
    from hmdo_geom.frame_range import parse_frames

    if spec is not None and spec.strip().isdigit():
        log.warning("calib sfm --frames %s: 'first N frames' is deprecated; write --frames :%s", spec, spec)
        spec = f":{spec.strip()}"
    selected = parse_frames(spec)
    return None if selected is None else tuple(selected.select(range(n_frames)))


def cmd_sfm(args: argparse.Namespace) -> int:
    from calibration.sfm import SfmOptions, calibrate_sfm, scale_from_board
    from hmdo_geom.dataset import provenance, read_session
    from hmdo_geom.rig import Rig, load_rig, save_rig

    session = read_session(args.session)
    if session.manifest is None:
        raise ValueError(f"{args.session}: no manifest.json: the SfM path needs synchronised frames")
    kd = None
    if args.known_distance_m:
        a, b, d = args.known_distance_m
        kd = (a, b, float(d))
        for c in (a, b):
            if c not in session.camera_names:
                raise ValueError(f"--known-distance-m: no camera {c!r}; cameras are {session.camera_names}")
    frames = _sfm_frames(args.frames, session.n_frames)
    opts = SfmOptions(frames=frames, intrinsics=load_rig(args.intrinsics) if args.intrinsics else None,
                      known_distance=kd)
    res = calibrate_sfm(session, args.work or args.out.parent / "sfm_work", options=opts)
    if not res.ok:
        raise ValueError(res.reason)
    rig = res.rig
    if args.board_session and kd is None:
        from calibration.boards import load_board
        from calibration.detect import detect_session

        board = load_board(args.board or args.board_session / "board.json")
        s = scale_from_board(rig, detect_session(read_session(args.board_session), board), board)
        if s is None:
            raise ValueError(f"{args.board_session}: no board length seen by two cameras in one frame")
        rig = Rig(cameras=tuple(c.with_pose(c.R, c.t * s) for c in rig), name=rig.name)
        res.scale_source = "board"
    rig = Rig(cameras=rig.cameras, name=session.manifest.rig_name, metadata={
        "provenance": provenance("hmdo calib sfm", config={k: str(v) for k, v in vars(args).items() if k != "func"}),
        "scale_source": res.scale_source, "colmap_mean_reprojection_px": res.rms_px})
    save_rig(args.out, rig)
    if res.scale_source == "none":
        log.warning("no metric scale (give --known-distance-m or --board-session): %s is in COLMAP's unit", args.out)
    log.info("wrote %s: %d cameras from %d images, %d points, mean reprojection %.3f px, scale: %s", args.out,
             len(rig), res.n_registered_images, res.n_points, res.rms_px, res.scale_source)
    return 0
