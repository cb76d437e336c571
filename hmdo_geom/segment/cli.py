"""``hmdo object segment`` and ``hmdo object train-segmenter``: object masks per view (paper §4.2, §5.1)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger("hmdo.segment")

GROUP_HELP = "object segmentation, pose and deformation (§4.2–4.3)"
GROUP_DESCRIPTION = ("Object stages: masks S_n per view (segment, train-segmenter), global pose by genetic search "
                     "(pose) and contact deformation (deform).")


def register(groups: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_deprecated_alias, add_frames_argument, add_group
    from hmdo_geom.segment.composites import CompositeOptions
    from hmdo_geom.segment.net import NetOptions

    sub = add_group(groups, "object", help=GROUP_HELP, description=GROUP_DESCRIPTION, examples=[
        "hmdo object segment session/ --method classical --template template/ --out masks/",
        "hmdo object segment session/ --method net --segment-model net.onnx --out masks/",
        "hmdo object train-segmenter --template template/ --backgrounds session/background --out net.onnx",
    ])

    p = add_command(sub, "segment", cmd_segment,
                    help="object masks S_n per camera and frame (classical: background plates + colour; net: ONNX)",
                    example="hmdo object segment session/ --method classical --template template/ --out masks/")
    p.add_argument("session", type=Path, help="capture session folder (cams/, background/, manifest.json)")
    p.add_argument("--method", choices=("classical", "net"), default="classical")
    p.add_argument("--out", required=True, type=Path, help="masks folder: <cam>/<frame:06d>.png, 255 object / 64 skin "
                   "in front / 0 (resumes)")
    p.add_argument("--segment-model", type=Path,
                   help="ONNX network (--method net), from `hmdo object train-segmenter`")
    add_deprecated_alias(p, "--model", "--segment-model", dest="segment_model", type=Path)
    add_frames_argument(p)
    p.add_argument("--background", type=Path,
                   help="folder of <cam>.png empty-studio plates (default SESSION/background)")
    p.add_argument("--template", type=Path,
                   help="template folder (or its mesh) whose vertex colours keep skin-like object colours in the "
                        "mask")
    p.add_argument("--grabcut", action="store_true", help="refine each classical mask with GrabCut")
    p.add_argument("--keep-hand", action="store_true", help="do not cut skin-coloured pixels out of the mask")

    p = add_command(sub, "train-segmenter", cmd_train,
                    help="train the encoder-decoder segmentation net on template composites, export ONNX (needs "
                         "the learn extra: torch)",
                    example="hmdo object train-segmenter --template template/ --backgrounds session/background "
                            "--out net.onnx --train-steps 800 --size-px 128 --hand-crops crops/")
    p.add_argument("--template", required=True, type=Path,
                   help="template folder (or its mesh) with vertex colours (object frame)")
    p.add_argument("--backgrounds", required=True, type=Path, help="folder of background images (e.g. the plates)")
    p.add_argument("--out", required=True, type=Path, help="ONNX file to write (+ .onnx.json sidecar)")
    p.add_argument("--hand-crops", type=Path, help="folder of RGBA hand crops (alpha = hand) pasted as occluders")
    add_deprecated_alias(p, "--hands", "--hand-crops", dest="hand_crops", type=Path)
    p.add_argument("--hand-poses", type=int, default=12,
                   help="random poses of the hand model rendered as occluders (0: none; building it takes ~10 s)")
    p.add_argument("--train-steps", type=int, default=800, help="SGD steps (cosine learning-rate decay over them)")
    add_deprecated_alias(p, "--steps", "--train-steps", dest="train_steps", type=int)
    p.add_argument("--batch", type=int, default=8, help="composites per step")
    p.add_argument("--size-px", type=int, default=CompositeOptions().size_wh[0],
                   help="network input width, pixels (height = 3/4 of it)")
    add_deprecated_alias(p, "--size", "--size-px", dest="size_px", type=int)
    p.add_argument("--width", type=int, default=8, help="channels of the first encoder stage")
    net = NetOptions()
    p.add_argument("--lr", type=float, default=net.lr, help="SGD learning rate (the paper's 1e-5 needs far more steps)")
    p.add_argument("--threads", type=int, default=net.threads, help="torch CPU threads (0: default)")
    p.add_argument("--max-minutes", type=float, default=net.max_seconds / 60.0,
                   help="wall-clock training budget (0: none)")
    p.add_argument("--seed", type=int, default=0, help="seeds the composites, the hand poses and the weights")


def cmd_segment(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.frame_range import parse_frames
    from hmdo_geom.segment.classical import ClassicalOptions
    from hmdo_geom.segment.session import segment_session

    opts = ClassicalOptions(grabcut=args.grabcut, remove_hand=not args.keep_hand)
    t0 = time.perf_counter()
    bars: list = []  # created on the first view, so a bad input fails before any progress bar is drawn

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(total=total, desc="segment", unit="view"))
        bars[0].update(done - bars[0].n)

    try:
        rep = segment_session(args.session, method=args.method, out=args.out, options=opts, model=args.segment_model,
                              frames=parse_frames(args.frames), background_dir=args.background, template=args.template,
                              progress=progress)
    finally:
        for bar in bars:
            bar.close()
    log.info("wrote %s: %s masks, %d views written, %d kept, %d empty (%.1f s)", args.out, rep["method"],
             rep["views_written"], rep["views_kept"], len(rep["empty_views"]), time.perf_counter() - t0)
    return 0


def input_size(width: int, depth: int) -> tuple[int, int]:
    """(W, H) of the network input for ``--size-px`` = W: H is 3/4 of W, both divisible by 2**depth."""
    m = 2 ** depth
    if width < 4 * m or width % m:
        raise ValueError(f"--size-px: expected a multiple of {m} of at least {4 * m}, got {width}")
    return width, max(m, int(round(width * 0.75 / m)) * m)


def cmd_train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.dataset import provenance
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.segment.composites import (
        CompositeGenerator,
        CompositeOptions,
        hand_occluders,
        load_backgrounds,
        load_hand_crops,
    )
    from hmdo_geom.segment.net import NetOptions, export_onnx, train_net

    try:
        import torch  # noqa: F401 - only to fail early with the extra's name
    except ImportError:
        print("hmdo: error: train-segmenter needs torch: pip install 'hmdo-geom[learn]'", file=sys.stderr)
        return 2
    if args.train_steps < 1:
        raise ValueError(f"--train-steps: expected at least 1, got {args.train_steps}")
    tpath = args.template / "template.ply" if args.template.is_dir() else args.template
    if not tpath.is_file():
        raise FileNotFoundError(f"{tpath}: no such template mesh")
    try:
        template = load_mesh(tpath)
    except Exception as exc:  # noqa: BLE001 - any loader failure is bad input naming the file
        raise ValueError(f"{tpath}: cannot load the template mesh ({exc})") from None
    net_opts = NetOptions(width=args.width, steps=args.train_steps, batch=args.batch, lr=args.lr, threads=args.threads,
                          max_seconds=60.0 * args.max_minutes)
    size = input_size(args.size_px, net_opts.depth)
    backgrounds = load_backgrounds(args.backgrounds)
    crops = load_hand_crops(args.hand_crops) if args.hand_crops is not None else []
    hands = hand_occluders(args.hand_poses, args.seed) if args.hand_poses > 0 else []
    comp = CompositeOptions(size_wh=size)
    gen = CompositeGenerator(template, backgrounds, hand_meshes=hands, hand_crops=crops, options=comp)
    with tqdm(total=args.train_steps, desc="train", unit="step") as bar:
        def progress(step: int, total: int, loss: float) -> None:
            bar.update(step - bar.n)
            bar.set_postfix(loss=f"{loss:.4f}")

        net, res = train_net(gen, net_opts, seed=args.seed, progress=progress)
    inputs = [tpath]
    meta = {"training": {"steps": len(res.losses), "seconds": round(res.seconds, 1), "threads": args.threads,
                         "loss_first": res.losses[0], "loss_last": float(sum(res.losses[-20:]) / len(res.losses[-20:])),
                         "net": res.options, "composites": dataclasses.asdict(comp),
                         "n_backgrounds": len(backgrounds), "n_hand_meshes": len(hands), "n_hand_crops": len(crops)},
            "provenance": provenance("hmdo object train-segmenter", config=vars_json(args), seed=args.seed,
                                     inputs=inputs)}
    export_onnx(net, args.out, res.input_hw, meta=meta)
    log.info("wrote %s: %d steps in %.0f s, loss %.4f → %.4f, input %d×%d", args.out, len(res.losses), res.seconds,
             res.losses[0], meta["training"]["loss_last"], size[0], size[1])
    return 0


def vars_json(args: argparse.Namespace) -> dict:
    """The parsed arguments as JSON-ready values (paths as strings, the handler dropped)."""
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "func"}
