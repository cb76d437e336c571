"""``hmdo synth board``: a ChArUco board moved through the rig's volume, rendered into every camera.

``--two-sided --upright``: a two-sided board held upright and turned about the vertical, so that the
cameras of a ring behind it see its (mirrored) back print while those in front see the front.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger("hmdo.synth")


def register_synth(sub: argparse._SubParsersAction) -> None:
    from hmdo_geom.board import Board
    from hmdo_geom.cli import add_command, add_deprecated_alias, add_n_frames_argument
    from hmdo_geom.synth.board import BoardSessionOptions

    o = BoardSessionOptions()
    p = add_command(sub, "board", cmd_board,
                    help="render a synthetic calibration session: a ChArUco board moving through the rig's volume "
                         "(true board poses and rig in truth/)",
                    example="hmdo synth board --rig rig.json --out board_session --n-frames 40 --scale 0.25 "
                            "--face-cameras --max-tilt-deg 40 --spread-m 0.3 --noise-dn 2\n  "
                            "hmdo synth board --rig rig.json --out ring_session --two-sided --upright --max-yaw-deg 60")
    p.add_argument("--rig", required=True, type=Path, help="rig.json (full resolution)")
    p.add_argument("--out", required=True, type=Path, help="session folder (existing images are kept: resume)")
    p.add_argument("--board", type=Path, help="board.json (default: ChArUco 7×5 squares of 50 mm, 35 mm markers)")
    add_n_frames_argument(p, default=40, help="board poses (frames) to render")
    p.add_argument("--scale", type=float, default=o.scale, help="image scale (0.25: 2048×1536 → 512×384)")
    p.add_argument("--supersample", type=int, default=o.supersample, help="rays per pixel along each axis")
    p.add_argument("--noise-dn", type=float, default=o.noise_dn, help="sensor noise, 8-bit DN")
    add_deprecated_alias(p, "--noise", "--noise-dn", dest="noise_dn", type=float)
    p.add_argument("--max-tilt-deg", type=float, default=o.max_tilt_deg,
                   help="board normal within this angle of +z (or of the direction to a random camera, "
                        "--face-cameras), degrees")
    add_deprecated_alias(p, "--max-tilt", "--max-tilt-deg", dest="max_tilt_deg", type=float)
    p.add_argument("--face-cameras", action="store_true", help="each frame the board faces a random camera")
    p.add_argument("--spread-m", type=float, default=o.center_spread, help="board centres within this radius, metres")
    add_deprecated_alias(p, "--spread", "--spread-m", dest="spread_m", type=float)
    p.add_argument("--min-height-m", type=float, default=o.min_height,
                   help="the whole board stays above this world height (0: the table top), metres")
    add_deprecated_alias(p, "--min-height", "--min-height-m", dest="min_height_m", type=float)
    p.add_argument("--ground-frame", action="store_true",
                   help="frame 0: the board flat on the table, centred on the origin (fixes the world frame: "
                        "`hmdo calib charuco --world-frame 0`)")
    p.add_argument("--two-sided", action="store_true",
                   help="the board is two-sided: its back carries the front mirrored, straight behind it (overrides "
                        "--board's two_sided)")
    p.add_argument("--thickness-m", type=float, default=None,
                   help=f"two-sided board: distance between its prints, metres (default: --board's, else "
                        f"{Board().thickness})")
    p.add_argument("--upright", action="store_true",
                   help="the board stands on its edge, front towards world −y, turned about the vertical "
                        "(--max-yaw-deg) and tilted up to --max-tilt-deg: cameras behind it see its back")
    p.add_argument("--max-yaw-deg", type=float, default=o.max_yaw_deg,
                   help="--upright: turn about the vertical within ± this, degrees")
    p.add_argument("--workers", type=int, default=2, help="processes rendering cameras in parallel")
    p.add_argument("--blind", action="append", default=[], metavar="CAMERA",
                   help="a camera that never sees the board (repeatable; exercises a cut-off rig)")
    p.add_argument("--seed", type=int, default=0)


def default_board():
    from hmdo_geom.board import Board

    return Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035, dictionary="DICT_4X4_50")


def cmd_board(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tqdm import tqdm

    from hmdo_geom.board import load_board
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.board import BoardSessionOptions, write_board_session

    rig = load_rig(args.rig)
    board = load_board(args.board) if args.board else default_board()
    if args.two_sided or args.thickness_m is not None:
        board = replace(board, two_sided=board.two_sided or args.two_sided,
                        thickness=board.thickness if args.thickness_m is None else args.thickness_m)
    if args.thickness_m is not None and not board.two_sided:
        raise ValueError("--thickness-m: only for a two-sided board (add --two-sided)")
    unknown = sorted(set(args.blind) - set(rig.names))
    if unknown:
        raise ValueError(f"--blind: no camera {unknown} in {args.rig}; cameras are {rig.names}")
    center = rig.metadata.get("options", {}).get("workspace_center", (0.0, 0.0, 0.15))
    opts = BoardSessionOptions(n_frames=args.n_frames, scale=args.scale, supersample=args.supersample,
                               noise_dn=args.noise_dn, max_tilt_deg=args.max_tilt_deg, center_spread=args.spread_m,
                               blind_cameras=tuple(args.blind), face_cameras=args.face_cameras,
                               min_height=args.min_height_m, ground_frame=args.ground_frame, upright=args.upright,
                               max_yaw_deg=args.max_yaw_deg)
    with tqdm(total=len(rig) * args.n_frames, desc="render board", unit="image", disable=None) as bar:
        res = write_board_session(args.out, rig, board, options=opts, seed=args.seed, center=tuple(center),
                                  progress=lambda done, total: bar.update(done - bar.n), workers=args.workers)
    vis, back = res["visible"], res["visible_back"]
    log.info("wrote %s: %d frames × %d cameras (%d rendered, %d kept); whole board inside the image per camera "
             "(of them, seen from behind): %s", args.out, res["n_frames"], len(rig), res["n_rendered"],
             res["n_skipped"], ", ".join(f"{c.name} {len(vis.get(c.name, []))} ({len(back.get(c.name, []))})"
                                         for c in rig))
    return 0
