"""``hmdo object deform``: the object's non-rigid deformation under the hand (paper §4.3)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger("hmdo.object")

EXAMPLE = ("hmdo object deform session --rig session/truth/rig.json --template template --poses seq "
           "--hands seq --masks masks --out seq --deform-iterations 4")


def register(groups: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_deprecated_alias, add_frames_argument, add_group
    from hmdo_geom.deform.energy import TERM_ORDER, EnergyWeights
    from hmdo_geom.deform.solver import DeformOptions

    sub = add_group(groups, "object", help="object segmentation, pose and deformation (§4.2–4.3)",
                    description="Object masks, global pose by genetic search with hand occlusion, and the "
                                "embedded-deformation solve under hand contact.",
                    examples=[EXAMPLE])
    p = add_command(sub, "deform", cmd_deform,
                    help="deform the posed template where the hand presses it (contact, silhouette, temporal, "
                         "rigidity, regularisation terms; Eq. 7–15)",
                    example=EXAMPLE)
    p.add_argument("session", type=Path, help="capture session folder")
    p.add_argument("--rig", required=True, type=Path, help="rig.json (at the masks' resolution)")
    p.add_argument("--template", required=True, type=Path, help="template folder: template.ply + graph.npz")
    p.add_argument("--poses", required=True, type=Path, help="SEQ folder (or its poses.json) with the object poses")
    p.add_argument("--hands", required=True, type=Path,
                   help="SEQ folder with hand/<frame>.ply (SESSION/truth stands in with the true hands)")
    p.add_argument("--out", required=True, type=Path, help="SEQ folder to write (complete frames are kept)")
    p.add_argument("--masks", type=Path,
                   help="object masks MASKS/<camera>/<frame>.png for the silhouette term (off without it)")
    w = EnergyWeights()
    p.add_argument("--terms", default=",".join(str(t) for t in DeformOptions().terms),
                   help="enabled terms, comma separated (for ablations)")
    p.add_argument("--weights", default=",".join(f"{getattr(w, str(t)):g}" for t in TERM_ORDER),
                   help="λ1..λ5 of Eq. 8 in the paper's order: contact, silhouette, temporal, rigid, reg")
    p.add_argument("--deform-iterations", type=int, default=DeformOptions().max_iterations,
                   help="outer iterations of the deformation solve (contacts re-detected in each)")
    add_deprecated_alias(p, "--iterations", "--deform-iterations", dest="deform_iterations", type=int)
    add_frames_argument(p, help="frames a:b to deform (b excluded; either end may be omitted; default: every posed "
                           "frame)")
    p.add_argument("--no-metrics", action="store_true", help="skip the per-frame penetration depth in the report")
    p.add_argument("--intersection", action="store_true",
                   help="also the voxelised hand-object intersection volumes per frame (~0.4 CPU s a 10k-vertex "
                        "frame)")



def _deform_frames(args: argparse.Namespace) -> tuple | None:
    """The posed frames within ``--frames a:b`` (None: every posed frame)."""
    from hmdo_geom.dataset import read_object_poses
    from hmdo_geom.frame_range import parse_frames

    selected = parse_frames(args.frames)
    return None if selected is None else tuple(selected.select(read_object_poses(args.poses)))


def cmd_deform(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.deform.energy import EnergyWeights, Term
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions, deform_sequence

    try:
        terms = tuple(Term(s.strip()) for s in args.terms.split(",") if s.strip())
    except ValueError:
        raise ValueError(f"--terms: got {args.terms!r}, expected names from {[str(t) for t in Term]}") from None
    try:
        lam = [float(s) for s in args.weights.split(",")]
    except ValueError:
        lam = []
    if len(lam) != 5:
        raise ValueError(f"--weights: got {args.weights!r}, expected 5 numbers (contact, silhouette, temporal, "
                         "rigid, reg)")
    if args.masks is not None and not args.masks.is_dir():
        raise FileNotFoundError(f"{args.masks}: no such masks folder (expected MASKS/<camera>/<frame>.png)")
    weights = EnergyWeights(contact=lam[0], silhouette=lam[1], temporal=lam[2], rigid=lam[3], reg=lam[4])
    deform = DeformOptions(weights=weights, terms=terms, max_iterations=args.deform_iterations)
    opts = SequenceDeformOptions(deform=deform, metrics=not args.no_metrics, intersection=args.intersection,
                                 frames=_deform_frames(args))
    bar = tqdm(total=None, unit="frame", desc="deform", disable=None)

    def progress(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        rep = deform_sequence(args.session, args.rig, args.template, args.poses, args.hands, args.out,
                              options=opts, masks_dir=args.masks, progress=progress)
    finally:
        bar.close()
    fr = rep["frames"]
    moved = [f for f in fr if f.get("reason") not in ("no hand", "no contact")]
    log.info("wrote %s: %d frames (%d deformed), reports/deform.json", args.out, len(fr), len(moved))
    return 0
