"""``hmdo synth scan``: a synthetic hand-held RGB-D scan of a doll on a table."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger("hmdo.synth")


def register_synth(sub: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_deprecated_alias, add_n_frames_argument
    from hmdo_geom.synth.cli import doll_vertices_default
    from hmdo_geom.synth.scan import ScanOptions

    o = ScanOptions()
    p = add_command(sub, "scan", cmd_scan,
                    help="render a synthetic RGB-D scan (colour/depth PNGs, intrinsics, true poses) of a doll",
                    example="hmdo synth scan --doll tiger --out scan --n-frames 24 --size-px 320 240 --radius-m 0.5")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--doll", help="doll kind (rat, ox, tiger, …; see `hmdo synth doll`)")
    src.add_argument("--mesh", type=Path, help="object mesh (base at the origin, +z up, metres)")
    p.add_argument("--out", required=True, type=Path, help="scan folder (complete frames are kept: resume)")
    add_n_frames_argument(p, default=o.n_frames, help="RGB-D frames of the orbit")
    p.add_argument("--size-px", type=int, nargs=2, default=o.size_wh, metavar=("W", "H"), help="image size, pixels")
    add_deprecated_alias(p, "--size", "--size-px", dest="size_px", type=int, nargs=2)
    p.add_argument("--radius-m", type=float, default=o.radius, help="orbit radius, metres")
    add_deprecated_alias(p, "--radius", "--radius-m", dest="radius_m", type=float)
    p.add_argument("--vertices", type=int, default=doll_vertices_default(), help="doll vertex count (with --doll)")
    p.add_argument("--noise-scale", type=float, default=1.0, help="multiplies the depth-noise model")
    p.add_argument("--seed", type=int, default=0)


def cmd_scan(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.synth.scan import ScanOptions, write_scan

    if args.doll:
        from hmdo_geom.synth.dolls import DOLL_KINDS, make_doll

        if args.doll not in DOLL_KINDS:
            raise ValueError(f"--doll: got {args.doll!r}, expected one of {', '.join(DOLL_KINDS)}")
        doll = make_doll(args.doll, seed=args.seed, target_vertices=args.vertices)
    else:
        if not args.mesh.is_file():
            raise FileNotFoundError(f"{args.mesh}: no such mesh file")
        doll = load_mesh(args.mesh)
        if doll.vertex_colors is None:
            from dataclasses import replace

            import numpy as np

            doll = replace(doll, vertex_colors=np.full((len(doll.vertices), 3), 180, dtype=np.uint8))
    base = ScanOptions()
    opts = ScanOptions(n_frames=args.n_frames, size_wh=tuple(args.size_px), radius=args.radius_m,
                       noise_a=base.noise_a * args.noise_scale, noise_b=base.noise_b * args.noise_scale)
    with tqdm(total=args.n_frames, desc="scan", unit="frame", disable=None) as bar:
        write_scan(args.out, doll, opts, seed=args.seed, config={"doll": args.doll, "mesh": str(args.mesh)},
                   progress=lambda i, n: bar.update(1))
    log.info("wrote %s (%d frames)", args.out, args.n_frames)
    return 0
