"""``hmdo reconstruct`` and ``hmdo evaluate``: the whole pipeline on a session, and its accuracy.

``reconstruct`` checks every input first (one line on stderr, exit 2, before any work), then runs the
stages of :func:`hmdo_geom.pipeline.reconstruct` with a progress bar per stage and writes the quality
report (``SEQ/report.json``, ``SEQ/report.html``). Rerunning the same command resumes a killed run.
``evaluate`` compares a sequence with a synthetic session's ``truth/`` (:mod:`hmdo_geom.evaluate`).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

log = logging.getLogger("hmdo.pipeline")

RECONSTRUCT_EXAMPLE = ("hmdo reconstruct session/ --rig session/truth/rig.json --template template/ --out seq/ "
                       "--keypoints session/kp2d.json --segment classical")
EVALUATE_EXAMPLE = "hmdo evaluate seq/ --truth session/ --json seq/evaluation.json"


def register(groups: argparse._SubParsersAction) -> None:
    """Add the top-level ``reconstruct`` and ``evaluate`` commands."""
    from hmdo_geom.cli import add_command

    p = add_command(groups, "reconstruct", cmd_reconstruct,
                    help="reconstruct a session: hand tracking, masks, object pose and deformation per frame "
                         "(resumes a killed run)", example=RECONSTRUCT_EXAMPLE)
    p.add_argument("session", type=Path, help="capture session folder")
    p.add_argument("--rig", required=True, type=Path, help="rig.json at the images' scale")
    p.add_argument("--template", required=True, type=Path, help="template folder (template.ply + graph.npz)")
    p.add_argument("--out", required=True, type=Path, help="sequence folder SEQ (complete frames are kept)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--keypoints", type=Path, help="kp2d.json of the session (default: SESSION/kp2d.json if present)")
    g.add_argument("--detector", choices=("mediapipe", "simulated"),
                   help="detect keypoints into SEQ/kp2d.json (simulated: synthetic sessions, reads truth/)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--masks", type=Path, help="object masks MASKS/<camera>/<frame:06d>.png (e.g. SESSION/truth/masks)")
    g.add_argument("--segment", choices=("classical", "net"), default="classical",
                   help="segment the images into SEQ/masks when --masks is not given")
    p.add_argument("--segment-model", type=Path, help="ONNX network of --segment net")
    p.add_argument("--frames", help="frame range a:b (b excluded; either may be omitted)")
    p.add_argument("--hand-model", type=Path, help="hand model .npz (HandModel.save); default the open hand model")
    p.add_argument("--noise-px", type=float, default=2.0, help="2D keypoint noise σ, pixels")
    p.add_argument("--population", type=int, default=500, help="object pose: first-frame population")
    p.add_argument("--iterations", type=int, default=20, help="object pose: first-frame generations")
    p.add_argument("--tracking-population", type=int, default=500, help="object pose: later-frame population")
    p.add_argument("--deform-iterations", type=int, default=6, help="deformation: outer iterations per frame")
    p.add_argument("--no-deform-metrics", action="store_true",
                   help="skip the per-frame intersection volume of the deform report")
    p.add_argument("--overlays", type=int, default=3, help="frames with mask/silhouette overlays of the pose stage")
    p.add_argument("--no-report", action="store_true", help="skip report.json / report.html")
    p.add_argument("--seed", type=int, default=0)

    p = add_command(groups, "evaluate", cmd_evaluate,
                    help="every accuracy metric of a reconstructed sequence against a synthetic session's truth/",
                    example=EVALUATE_EXAMPLE)
    p.add_argument("seq", type=Path, help="reconstructed sequence folder SEQ")
    p.add_argument("--truth", required=True, type=Path, help="synthetic session folder (with truth/)")
    p.add_argument("--json", type=Path, help="write the metrics here (default SEQ/evaluation.json)")
    p.add_argument("--voxel-mm", type=float, default=1.0, help="voxel edge of the intersection volume, mm")


def parse_range(spec: str | None) -> tuple[int, int] | None:
    """``"a:b"`` (either side may be empty; ``"k"`` for one frame) → (a, b), b excluded; None → None."""
    if spec is None:
        return None
    try:
        if ":" in spec:
            a_s, b_s = spec.split(":", 1)
            a = int(a_s) if a_s.strip() else 0
            b = int(b_s) if b_s.strip() else 1 << 30
        else:
            a = int(spec)
            b = a + 1
    except ValueError:
        raise ValueError(f"--frames: expected a:b (integers, b excluded), got {spec!r}") from None
    if not 0 <= a < b:
        raise ValueError(f"--frames: expected 0 <= a < b, got {spec!r}")
    return a, b


def _simulated_detector(seed: int):
    def detect(session_root: Path):
        from hmdo_geom.synth.keypoints import simulate_session_keypoints

        if not (Path(session_root) / "truth").is_dir():
            raise ValueError(f"{session_root}: --detector simulated needs a synthetic session with truth/")
        return simulate_session_keypoints(session_root, None, seed)

    return detect


def cmd_reconstruct(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions, reconstruct

    t0 = time.perf_counter()
    if not args.rig.is_file():
        raise FileNotFoundError(f"{args.rig}: no such rig file")
    keypoints = args.keypoints
    if keypoints is None and args.detector is None:
        keypoints = args.session / "kp2d.json"
        if not keypoints.is_file():
            raise FileNotFoundError(f"{keypoints}: no keypoints; pass --keypoints or --detector")
    if args.deform_iterations < 1 or args.population < 2 or args.iterations < 1 or args.tracking_population < 2:
        raise ValueError("--population/--tracking-population (>= 2), --iterations/--deform-iterations (>= 1)")
    pose = PoseSearchOptions(population=args.population, iterations=args.iterations,
                             tracking_population=args.tracking_population)
    deform = SequenceDeformOptions(deform=DeformOptions(max_iterations=args.deform_iterations),
                                   metrics=not args.no_deform_metrics)
    opts = ReconstructOptions(keypoints=keypoints, detector=args.detector, masks=args.masks, segment=args.segment,
                              segment_model=args.segment_model, frames=parse_range(args.frames),
                              noise_px=args.noise_px, hand_model=args.hand_model, pose=pose, deform=deform,
                              overlay_frames=args.overlays, seed=args.seed)
    if args.masks is not None and args.masks.resolve().parent.name == "truth":
        log.info("object masks from ground truth (%s), standing in for segmented ones", args.masks)
    bars: dict = {}

    def progress(stage: str, done: int, total: int) -> None:
        if stage not in bars:
            for b in bars.values():
                b.close()
            bars.clear()
            bars[stage] = tqdm(total=total, desc=stage, unit="view" if stage == "masks" else "frame",
                               disable=not log.isEnabledFor(logging.INFO))
        bars[stage].total = total
        bars[stage].update(done - bars[stage].n)

    try:
        res = reconstruct(args.session, args.rig, args.template, args.out, opts, progress=progress,
                          detect=_simulated_detector(args.seed) if args.detector == "simulated" else None)
    finally:
        for b in bars.values():
            b.close()
    for stage, rec in res.stages.items():
        spf = rec["seconds_per_frame"]
        log.info("%-12s %3d frames (%d kept) %s", stage, rec["frames"], rec["kept"],
                 f"{spf:.2f} s/frame" if spf is not None else "")
    if not args.no_report:
        from hmdo_geom.report import write_report

        rep = write_report(args.out, args.session, args.rig)
        log.info("wrote %s and %s: %d frames flagged", rep["json"], rep["html"], rep["n_flagged"])
    log.info("reconstructed %s into %s (%.1f s)", args.session, args.out, time.perf_counter() - t0)
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    import sys

    from hmdo_geom.evaluate import EvaluateOptions, evaluate_sequence, markdown_table
    from hmdo_geom.fileio import write_json

    if not args.voxel_mm > 0:
        raise ValueError(f"--voxel-mm: expected a positive voxel edge, got {args.voxel_mm}")
    res = evaluate_sequence(args.seq, args.truth, EvaluateOptions(voxel_mm=args.voxel_mm))
    out = args.json if args.json is not None else args.seq / "evaluation.json"
    write_json(out, res)
    sys.stdout.write(markdown_table(res) + "\n")
    log.info("wrote %s", out)
    return 0
