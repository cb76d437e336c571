"""``hmdo demo``: the whole workflow on the built-in synthetic world (:mod:`hmdo_geom.demo`)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

log = logging.getLogger("hmdo.demo")

EXAMPLE = ("hmdo demo --out demo_out                 # everything, 3–6 min on 2 cores\n"
           "  hmdo demo --out demo_out --print > demo.sh   # the same chain as a shell script\n"
           "  hmdo demo --out demo_out --steps reconstruct,evaluate\n"
           "  hmdo demo --out demo_sim --detector simulated  # the synthetic world's simulated 2D detector")


def register(groups: argparse._SubParsersAction) -> None:
    """Add the top-level ``demo`` command."""
    from hmdo_geom.cli import add_command, add_n_frames_argument
    from hmdo_geom.demo import DETECTORS, DemoOptions

    d = DemoOptions()  # every default is the options' own
    p = add_command(groups, "demo", cmd_demo,
                    help="the whole workflow on the synthetic world: scan → template, board → calibrated rig, "
                         "emulated-trigger capture → session, reconstruct → evaluate (resumes)", example=EXAMPLE)
    p.add_argument("--out", type=Path, default=d.out, help="demo folder (complete steps are kept)")
    p.add_argument("--doll", default=d.doll, help="doll kind (rat, ox, tiger, …)")
    p.add_argument("--form", default=d.form, choices=("poke", "pinch", "squeeze", "rotate"))
    add_n_frames_argument(p, default=d.frames, help="frames of the take")
    p.add_argument("--scale", type=float, default=d.scale, help="image scale (0.25: 2048×1536 → 512×384)")
    p.add_argument("--board-frames", type=int, default=d.board_frames, help="frames of the calibration take")
    p.add_argument("--cameras", type=int, default=d.cameras, help="cameras of the synthetic studio")
    p.add_argument("--scan-frames", type=int, default=d.scan_frames, help="RGB-D frames of the template scan")
    p.add_argument("--template-vertices", type=int, default=d.template_vertices,
                   help="vertices of the remeshed template")
    p.add_argument("--graph-nodes", type=int, default=d.graph_nodes, help="deformation-graph nodes")
    p.add_argument("--workers", type=int, default=d.workers, help="processes rendering the board")
    p.add_argument("--detector", default=d.detector, choices=DETECTORS,
                   help="2D hand keypoints: mediapipe on the captured images, or the synthetic world's simulated "
                        "detector (world/kp2d.json)")
    p.add_argument("--steps", help="comma-separated step names to run (default: all; see --print)")
    p.add_argument("--print", action="store_true", help="print the hmdo commands as a bash script; run nothing")
    p.add_argument("--seed", type=int, default=d.seed)


def cmd_demo(args: argparse.Namespace) -> int:
    from hmdo_geom.cli import main
    from hmdo_geom.demo import DemoOptions, demo_steps, run_demo, shell_script

    o = DemoOptions(out=args.out, doll=args.doll, form=args.form, frames=args.n_frames, scale=args.scale,
                    board_frames=args.board_frames, cameras=args.cameras, scan_frames=args.scan_frames,
                    template_vertices=args.template_vertices, graph_nodes=args.graph_nodes, workers=args.workers,
                    detector=args.detector, seed=args.seed)
    if args.print:
        sys.stdout.write(shell_script(demo_steps(o)))
        return 0
    only = {s.strip() for s in args.steps.split(",") if s.strip()} if args.steps else None
    try:
        res = run_demo(o, run=main, only=only)
    except RuntimeError as exc:
        print(f"hmdo: error: {exc}", file=sys.stderr)
        return 1
    sys.stdout.write((o.out / "demo.md").read_text())
    log.info("demo done in %.0f s: read %s; open %s", res["seconds"], o.out / "demo.md", o.out / "seq" / "report.html")
    return 0
