"""``hmdo object pose``: the object's global pose per frame from masks (paper §4.2)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger("hmdo.object")


def register(groups: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_deprecated_alias, add_frames_argument, add_group
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.objpose.track import track_object

    sub = add_group(groups, "object", help="object segmentation, pose and deformation (§4.2–4.3)",
                    description="Object masks per view, the object's global pose by a genetic search over "
                                "hand-occluded silhouettes, and its deformation.",
                    examples=["hmdo object pose session/ --rig rig.json --template template/ "
                              "--masks session/truth/masks --out seq/"])
    p = add_command(sub, "pose", cmd_pose,
                    help="object pose per frame by a genetic search over hand-occluded silhouettes (Eq. 5-6)",
                    example="hmdo object pose session/ --rig session/truth/rig.json --template "
                            "session/truth/object.ply --masks session/truth/masks --hands session/truth --out seq/ "
                            "--population 500 --generations 20")
    p.add_argument("session", type=Path, help="capture session folder (images back the overlays)")
    p.add_argument("--rig", required=True, type=Path, help="rig.json at the masks' resolution")
    p.add_argument("--template", required=True, type=Path,
                   help="template folder (its template.ply; a bare mesh .ply/.obj/.off also works), object frame")
    p.add_argument("--masks", required=True, type=Path,
                   help="MASKS/<camera>/<frame:06d>.png: 255 object, 64 skin seen in front (hides the object), "
                        "0 background")
    p.add_argument("--hands", type=Path,
                   help="folder holding hand/<frame:06d>.ply in the world frame (a SEQ, or SESSION/truth for "
                        "ground-truth hands); without it no hand occlusion")
    p.add_argument("--out", required=True, type=Path, help="sequence folder SEQ (poses.json, reports/, overlays/)")
    o, kw = PoseSearchOptions(), _keyword_defaults(track_object)
    p.add_argument("--population", type=int, default=o.population, help="first-frame population")
    p.add_argument("--generations", type=int, default=o.iterations, help="first-frame GA generations")
    add_deprecated_alias(p, "--iterations", "--generations", dest="generations", type=int)
    p.add_argument("--tracking-population", type=int, default=o.tracking_population,
                   help="later-frame population (default %(default)s; the paper: 500)")
    p.add_argument("--tracking-generations", type=int, default=o.tracking_iterations,
                   help="later-frame GA generations")
    add_deprecated_alias(p, "--tracking-iterations", "--tracking-generations", dest="tracking_generations", type=int)
    p.add_argument("--method", choices=("ga", "cma", "ga+refine"), default=str(o.method))
    p.add_argument("--init", choices=("uniform", "normal"), default=str(o.init))
    p.add_argument("--lambda-o", type=float, default=o.lambda_o, help="weight of the pose-change regulariser (Eq. 5)")
    p.add_argument("--smoothing", type=float, default=kw["smoothing"], help="temporal smoothing weight (0: off)")
    add_frames_argument(p, help="frames a:b to process (b excluded; either end may be omitted; default: all with "
                           "masks)")
    p.add_argument("--overlays", type=int, default=kw["overlay_frames"], help="number of frames with overlays")
    p.add_argument("--seed", type=int, default=kw["seed"])


def _keyword_defaults(func) -> dict:
    """The keyword defaults of ``func`` (the library's own defaults of the flags that map onto them)."""
    import inspect

    return {k: v.default for k, v in inspect.signature(func).parameters.items() if v.default is not v.empty}



def cmd_pose(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from hmdo_geom.frame_range import parse_frames
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.objpose.track import load_template, mask_frames, track_object
    from hmdo_geom.rig import load_rig

    if not args.session.is_dir():
        raise FileNotFoundError(f"{args.session}: session folder not found")
    if not args.rig.is_file():
        raise FileNotFoundError(f"{args.rig}: rig file not found")
    rig = load_rig(args.rig)
    template = load_template(args.template)
    if args.hands is not None and not (args.hands / "hand").is_dir():
        raise FileNotFoundError(f"{args.hands}: no hand/ folder (expected hand/<frame:06d>.ply, world frame)")
    selected = parse_frames(args.frames)
    frames = None if selected is None else selected.select(mask_frames(args.masks, rig.names))
    options = PoseSearchOptions(population=args.population, iterations=args.generations,
                                tracking_population=args.tracking_population,
                                tracking_iterations=args.tracking_generations, method=args.method, init=args.init,
                                lambda_o=args.lambda_o)
    if args.hands is not None and args.hands.resolve().name == "truth":
        log.info("hand occlusion from ground-truth hands (%s), standing in for tracked ones", args.hands)
    bar = tqdm(total=None, unit="frame", desc="object pose", disable=None)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        report = track_object(args.session, rig, template, args.masks, out=args.out, hands_dir=args.hands,
                              options=options, seed=args.seed, frames=frames,
                              smoothing=args.smoothing, overlay_frames=args.overlays, progress=progress,
                              config={"argv": {k: str(v) for k, v in vars(args).items() if k != "func"}})
    finally:
        bar.close()
    if report["n_ok"] == 0:
        reasons = sorted({f["reason"] for f in report["frames"] if f["reason"]})
        raise ValueError(f"{args.masks}: no frame gave a pose: {'; '.join(reasons)}")
    log.info("wrote %s: %d/%d frames, mIoU %.2f%% (raw %.2f%%), first frame %.1f s, later %.2f s/frame",
             args.out / "poses.json", report["n_ok"], report["n_frames"], 100 * report["miou_mean"],
             100 * report["miou_raw_mean"], report["seconds_initial_mean"] or np.nan,
             report["seconds_tracking_mean"] or np.nan)
    return 0
