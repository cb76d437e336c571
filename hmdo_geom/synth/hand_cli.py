"""``hmdo synth hand`` and ``hmdo synth sequence``: the open hand model and interaction sequences."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("hmdo.synth")


def register_synth(sub: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_deprecated_alias, add_n_frames_argument
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.sequence import SequenceOptions

    p = add_command(sub, "hand", cmd_hand, help="write the open hand model's rest surface (watertight, genus 0)",
                    example="hmdo synth hand --out hand.ply --side right --hand-model-out hand_model.npz")
    p.add_argument("--out", required=True, type=Path, help="mesh file to write (.ply, .obj or .off)")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--hand-model-out", type=Path,
                   help="also write the whole model (mesh, weights, skeleton) as .npz (for --hand-model)")
    add_deprecated_alias(p, "--model", "--hand-model-out", dest="hand_model_out", type=Path)

    p = add_command(sub, "sequence", cmd_sequence,
                    help="render a synthetic hand–doll interaction session with ground truth (110 fps)",
                    example="hmdo synth sequence --doll tiger --form squeeze --n-frames 60 --out seq/")
    p.add_argument("--doll", required=True, help="a doll kind (tiger, rabbit, …) or a mesh file in the doll frame")
    seq, det = SequenceOptions(), SimulatedDetectorOptions()
    p.add_argument("--form", choices=("poke", "pinch", "squeeze", "rotate"), default=str(seq.form))
    add_n_frames_argument(p, default=seq.n_frames, help="frames of the interaction")
    p.add_argument("--fps", type=float, default=seq.fps)
    p.add_argument("--out", required=True, type=Path, help="session folder (complete frames are kept: resume)")
    p.add_argument("--rig", type=Path, help="rig.json (default: the synthetic 10-camera rig, seed 0)")
    p.add_argument("--scale", type=float, default=RenderOptions().scale,
                   help="image scale (0.25: 2048×1536 → 512×384)")
    p.add_argument("--oracle", action="store_true", default=det.oracle,
                   help="simulated detector: the oracle model (for tests of other stages) instead of the honest one")
    p.add_argument("--noise-px", type=float, default=det.noise_px,
                   help="simulated detector noise, pixels (the oracle model's)")
    p.add_argument("--outlier-rate", type=float, default=det.outlier_rate,
                   help="simulated detector outlier fraction")
    p.add_argument("--no-forearm", dest="forearm", action="store_false", default=seq.forearm,
                   help="render the hand alone, without its forearm (the world before the forearm)")
    p.add_argument("--no-skin", dest="skin", action="store_false", default=seq.skin,
                   help="flat skin colour: no skin texture, palm/back contrast, nails or wrap lighting")
    p.add_argument("--material", choices=("plush", "stiff"), default="plush",
                   help="doll material preset: plush (25 mm presses, the suite's) or stiff (8 mm)")
    p.add_argument("--seed", type=int, default=RenderOptions().seed)

    p = add_command(sub, "check", cmd_check,
                    help="re-measure a synthetic interaction truth frame by frame (exit 1 when a frame is invalid)",
                    example="hmdo synth check seq/ --json seq/truth/check.json")
    p.add_argument("session", type=Path, help="session folder written by `hmdo synth sequence`")
    p.add_argument("--json", type=Path, help="also write the per-frame report as JSON")


def cmd_hand(args: argparse.Namespace) -> int:
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.mesh.io import save_mesh
    from hmdo_geom.mesh.topology import topology_report

    t0 = time.perf_counter()
    if args.hand_model_out is not None:
        model = HandModel.build(args.side)
        mesh = model.posed_mesh(model.zero_pose())
        model.save(args.hand_model_out)
    else:
        from hmdo_geom.hand.surface import make_hand_surface

        mesh = make_hand_surface(args.side)
    rep = topology_report(mesh)
    save_mesh(args.out, mesh)
    ext = 100 * np.subtract(rep.bbox_max, rep.bbox_min)
    log.info("wrote %s: %s hand, %d vertices, %d faces, %.1f×%.1f×%.1f cm, watertight=%s genus=%s (%.1f s)",
             args.out, args.side, rep.n_vertices, rep.n_faces, *ext, rep.is_watertight, rep.genus,
             time.perf_counter() - t0)
    return 0


def cmd_sequence(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.dolls import DOLL_KINDS, make_doll
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import make_rig
    from hmdo_geom.synth.sequence import PlanError, TruthInvalid, sequence_options, write_interaction_sequence

    if args.n_frames < 1:
        raise ValueError(f"--n-frames: expected at least 1, got {args.n_frames}")
    if args.doll in DOLL_KINDS:
        doll, name = make_doll(args.doll, seed=args.seed, target_vertices=7000), args.doll
    else:
        from hmdo_geom.mesh.io import load_mesh

        path = Path(args.doll)
        if not path.is_file():
            raise FileNotFoundError(f"--doll: {args.doll!r} is neither a doll kind ({', '.join(DOLL_KINDS)}) "
                                    "nor a mesh file")
        doll, name = load_mesh(path), path.stem
    rig = load_rig(args.rig) if args.rig is not None else make_rig(seed=0)
    t0 = time.perf_counter()
    model = HandModel.build("right")
    det_defaults = SimulatedDetectorOptions()
    if not args.oracle and (args.noise_px != det_defaults.noise_px or args.outlier_rate != det_defaults.outlier_rate):
        log.warning("--noise-px/--outlier-rate set the oracle model's noise; without --oracle the honest model "
                    "(MediaPipe's measured errors) ignores them")
    opts = sequence_options(args.material, form=args.form, n_frames=args.n_frames, fps=args.fps,
                            render=RenderOptions(scale=args.scale, seed=args.seed), forearm=args.forearm,
                            skin=args.skin,
                            detector=SimulatedDetectorOptions(oracle=args.oracle, noise_px=args.noise_px,
                                                              outlier_rate=args.outlier_rate))
    try:
        with tqdm(total=args.n_frames, desc="sequence", unit="frame", disable=args.n_frames < 2) as bar:
            rep = write_interaction_sequence(args.out, rig, doll, options=opts, hand=model, seed=args.seed,
                                             doll_name=name, progress=lambda d, n: bar.update(d - bar.n))
    except (PlanError, TruthInvalid) as exc:  # no truth is written: the session's earlier frames stay as they were
        log.error("%s: %s %s, seed %d: %s", args.out, name, args.form, args.seed, exc)
        return 1
    pen = [max(f.get("max_penetration_mm", 0.0), f.get("max_hand_penetration_mm", 0.0)) for f in rep["frames"]]
    disp = [f.get("max_displacement_mm", 0.0) for f in rep["frames"]]
    log.info("wrote %s: %s %s, %d frames at %.0f fps; max interpenetration %.3f mm, max contact displacement "
             "%.1f mm (%.1f s)", args.out, args.form, name, args.n_frames, args.fps, max(pen), max(disp),
             time.perf_counter() - t0)
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from hmdo_geom.fileio import write_json
    from hmdo_geom.synth.truth_check import check_truth_session

    checks = check_truth_session(args.session)
    header = (f"{'frame':>5} {'free':>4} {'displ mm':>8} {'gap mm':>6} {'stretch':>7} {'pen mm':>11} "
              f"{'folds':>5}  verdict")
    lines = [header]
    for c in checks:
        lines.append(f"{c.frame:>5} {'yes' if c.free else '':>4} {c.max_displacement_mm:>8.1f} {c.hand_gap_mm:>6.1f} "
                     f"{c.max_edge_stretch:>7.2f} {c.max_penetration_mm:>5.2f}/{c.max_hand_penetration_mm:<5.2f} "
                     f"{c.n_flipped_faces:>5}  {'ok' if c.ok else '; '.join(c.problems)}")
    bad = [c.frame for c in checks if not c.ok]
    log.info("%s\n%s", args.session, "\n".join(lines))
    if args.json is not None:
        write_json(args.json, {"session": str(args.session), "valid": not bad, "frames": [c.to_dict() for c in checks]})
    if bad:
        log.error("%s: truth invalid in %d of %d frames: %s", args.session, len(bad), len(checks),
                  ", ".join(map(str, bad)))
        return 1
    log.info("%s: truth valid in all %d frames", args.session, len(checks))
    return 0
