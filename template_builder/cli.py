"""``hmdo template …``: fuse an RGB-D scan, repair a mesh into a template, build its graph, check it."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("hmdo.template")


def register(groups: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_group

    sub = add_group(groups, "template", help="build a doll template: fuse, repair, graph, check",
                    description="RGB-D scan → coarse mesh → watertight genus-0 template + deformation graph.",
                    examples=[
                        "hmdo synth scan --doll tiger --out scan",
                        "hmdo template fuse scan --out fused.ply",
                        "hmdo template repair fused.ply --out template",
                        "hmdo template check template",
                    ])
    _register_fuse(sub, add_command)
    _register_repair(sub, add_command)
    _register_graph(sub, add_command)
    _register_check(sub, add_command)


def _register_fuse(sub: argparse._SubParsersAction, add_command) -> None:
    from hmdo_geom.cli import add_deprecated_alias, add_input_argument
    from template_builder.fuse import FuseOptions, PoseMethod
    from template_builder.odometry import PoseOptions

    o, po = FuseOptions(), PoseOptions()
    p = add_command(sub, "fuse", cmd_fuse, help="TSDF-fuse an RGB-D scan folder into a coarse coloured mesh",
                    example="hmdo template fuse scan --out fused.ply --voxel-m 0.003 --depth-max-m 1.5")
    add_input_argument(p, "scan", old="--scan", help="folder with color/, depth/ (+ intrinsics.json, poses)")
    p.add_argument("--out", required=True, type=Path, help="mesh to write (.ply); a .json report is written beside")
    p.add_argument("--estimate-poses", action="store_true", help="ignore given poses and estimate them")
    p.add_argument("--pose-method", choices=tuple(PoseMethod), default=o.pose_method,
                   help="estimated poses: chained RGB-D odometry + ICP, or the pose graph with loop closures")
    p.add_argument("--no-loop-closure", action="store_true", help="--pose-method pose-graph: odometry edges only")
    p.add_argument("--loop-max-angle-deg", type=float, default=po.loop_max_angle_deg,
                   help="--pose-method pose-graph: largest optical-axis angle of a loop-closure pair, degrees")
    p.add_argument("--pose-voxel-m", type=float, default=po.voxel_m,
                   help="--pose-method pose-graph: finest ICP voxel, metres (default: median depth / 100)")
    p.add_argument("--intrinsics-px", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"),
                   help="pinhole intrinsics, pixels, when the folder has no intrinsics.json")
    add_deprecated_alias(p, "--intrinsics", "--intrinsics-px", dest="intrinsics_px", type=float, nargs=4)
    p.add_argument("--depth-scale", type=float, help="depth units per metre (default: intrinsics.json or 1000)")
    for new, old, default, what in (("--voxel-m", "--voxel", o.voxel_size, "TSDF voxel size, metres"),
                                    ("--depth-max-m", "--depth-max", o.depth_max, "ignore depths beyond, metres")):
        p.add_argument(new, type=float, default=default, help=what)
        add_deprecated_alias(p, old, new, dest=new[2:].replace("-", "_"), type=float)
    p.add_argument("--weight-threshold", type=float, default=o.weight_threshold,
                   help="minimum TSDF weight on the surface")
    for new, old in (("--crop-min-m", "--crop-min"), ("--crop-max-m", "--crop-max")):
        p.add_argument(new, type=float, nargs=3, metavar=("X", "Y", "Z"), help="crop box corner, world, metres")
        add_deprecated_alias(p, old, new, dest=new[2:].replace("-", "_"), type=float, nargs=3)
    p.add_argument("--keep-table", action="store_true", help="do not remove the dominant plane")
    p.add_argument("--keep-all", action="store_true", help="keep every piece (not only the largest)")


def _register_repair(sub: argparse._SubParsersAction, add_command) -> None:
    from hmdo_geom.cli import add_deprecated_alias, add_input_argument
    from template_builder.graph import GraphOptions
    from template_builder.repair import PARTS_MODES, RepairOptions

    o = RepairOptions()
    p = add_command(sub, "repair", cmd_repair,
                    help="repair a mesh into a watertight genus-0 template (template.ply/json, graph.npz)",
                    example="hmdo template repair fused.ply --out template --vertices 9000 --graph-nodes 600")
    add_input_argument(p, "mesh", old="--mesh", help="input mesh (.ply, .obj, .off)")
    p.add_argument("--out", required=True, type=Path, help="template folder to write")
    p.add_argument("--vertices", type=int, default=o.target_vertices, help="target vertex count (paper: 6,000–13,000)")
    p.add_argument("--edge-length-m", type=float, help="target edge length, metres (overrides --vertices)")
    add_deprecated_alias(p, "--edge-length", "--edge-length-m", dest="edge_length_m", type=float)
    p.add_argument("--no-remesh", action="store_true", help="keep the repaired connectivity")
    p.add_argument("--volumetric", action="store_true", help="always run the volumetric genus-0 pass")
    p.add_argument("--voxels", type=int, default=o.voxel_resolution,
                   help="voxels along the longest side (volumetric pass; the union pass: at least)")
    p.add_argument("--parts", choices=PARTS_MODES, default=o.parts,
                   help="separate touching/overlapping shells: fuse their union, keep the largest, "
                        "or auto (union when two shells touch)")
    p.add_argument("--voxels-per-thickness", type=float, default=o.voxels_per_thickness,
                   help="union pass: voxels across the thinnest part")
    p.add_argument("--max-voxels", type=int, default=o.max_voxels, help="union pass: grid size budget")
    p.add_argument("--graph-nodes", type=int, default=GraphOptions().n_nodes,
                   help="deformation-graph nodes (0: no graph.npz)")
    p.add_argument("--seed", type=int, default=GraphOptions().seed)


def _register_graph(sub: argparse._SubParsersAction, add_command) -> None:
    from hmdo_geom.cli import add_deprecated_alias, add_input_argument
    from template_builder.graph import GraphOptions

    o = GraphOptions()
    p = add_command(sub, "graph", cmd_graph, help="(re)build graph.npz for a template folder",
                    example="hmdo template graph template --graph-nodes 600")
    add_input_argument(p, "template", old="--template", help="template folder (template.ply)")
    p.add_argument("--graph-nodes", type=int, default=o.n_nodes, help="deformation-graph nodes")
    add_deprecated_alias(p, "--nodes", "--graph-nodes", dest="graph_nodes", type=int)
    p.add_argument("--k", type=int, default=o.k, help="nodes per vertex")
    p.add_argument("--seed", type=int, default=o.seed)


def _register_check(sub: argparse._SubParsersAction, add_command) -> None:
    from hmdo_geom.cli import add_deprecated_alias, add_input_argument
    from template_builder.repair import RepairOptions

    p = add_command(sub, "check", cmd_check,
                    help="print a template's validity report; exit 1 when it is not a valid template",
                    example="hmdo template check template --json template/check.json")
    add_input_argument(p, "template", old="--template",
                       help="template folder (its template.ply) or any mesh file")
    add_deprecated_alias(p, "--mesh", "TEMPLATE", dest="_old_template")
    p.add_argument("--max-faces", type=int, default=RepairOptions().max_faces)
    p.add_argument("--json", type=Path, help="write the report to this file (instead of stdout)")


def _load(path: Path):
    from hmdo_geom.mesh.io import load_mesh

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such mesh file")
    return load_mesh(path)


def cmd_fuse(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.dataset import provenance
    from hmdo_geom.fileio import write_json
    from hmdo_geom.mesh.io import save_mesh
    from template_builder.fuse import FuseOptions, fuse_rgbd, read_rgbd_folder
    from template_builder.odometry import PoseOptions

    K = None
    if args.intrinsics_px:
        fx, fy, cx, cy = args.intrinsics_px
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    seq = read_rgbd_folder(args.scan, K=K, depth_scale=args.depth_scale)
    opts = FuseOptions(voxel_size=args.voxel_m, depth_max=args.depth_max_m, weight_threshold=args.weight_threshold,
                       use_poses=not args.estimate_poses, crop_min=args.crop_min_m, crop_max=args.crop_max_m,
                       remove_plane=not args.keep_table, keep_largest=not args.keep_all, pose_method=args.pose_method,
                       poses=PoseOptions(loop_closure=not args.no_loop_closure, voxel_m=args.pose_voxel_m,
                                         loop_max_angle_deg=args.loop_max_angle_deg))
    with tqdm(desc="poses", unit="pair", disable=None if args.estimate_poses else True) as pbar, \
            tqdm(total=len(seq.color_paths), desc="fuse", unit="frame", disable=None) as bar:
        def pose_step(done: int, total: int) -> None:
            pbar.total = total
            pbar.update(done - pbar.n)

        res = fuse_rgbd(seq, opts, progress=lambda i, n: bar.update(1), pose_progress=pose_step)
    if res.reason:
        raise ValueError(f"{args.scan}: fusion failed: {res.reason}")
    save_mesh(args.out, res.mesh)
    write_json(args.out.with_suffix(".json"), {
        "pose_source": res.pose_source, "timings_s": res.timings_s, "n_vertices": len(res.mesh.vertices),
        "n_faces": len(res.mesh.faces), "plane": None if res.plane is None else res.plane.tolist(),
        "cam_from_world": [p.tolist() for p in res.cam_from_world], "pose_report": res.pose_report,
        "provenance": provenance("hmdo template fuse", config=vars_json(args))})
    log.info("wrote %s: %d vertices (%s poses, %.3f s/frame)", args.out, len(res.mesh.vertices), res.pose_source,
             res.timings_s["per_frame"])
    return 0


def vars_json(args: argparse.Namespace) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "func"}


def cmd_repair(args: argparse.Namespace) -> int:
    from hmdo_geom.dataset import provenance, write_template
    from template_builder.graph import GraphOptions, build_deformation_graph
    from template_builder.repair import RepairOptions, repair_mesh
    from template_builder.report import build_report

    mesh = _load(args.mesh)
    opts = RepairOptions(target_vertices=args.vertices, target_edge_length=args.edge_length_m,
                         remesh=not args.no_remesh, force_volumetric=args.volumetric,
                         voxel_resolution=args.voxels, parts=args.parts,
                         voxels_per_thickness=args.voxels_per_thickness, max_voxels=args.max_voxels)
    t0 = time.perf_counter()
    res = repair_mesh(mesh, opts)
    t_rep = time.perf_counter() - t0
    graph = None
    t_graph = 0.0
    if args.graph_nodes and res.valid:
        t1 = time.perf_counter()
        graph = build_deformation_graph(res.mesh, GraphOptions(n_nodes=args.graph_nodes, seed=args.seed)).to_npz_dict()
        t_graph = time.perf_counter() - t1
    report = build_report(input_mesh=mesh, output_mesh=res.mesh, input_report=res.input_report,
                          check=res.check.to_dict(), steps=res.steps, volumetric=res.volumetric,
                          timings={"repair": t_rep, "graph": t_graph})
    write_template(args.out, res.mesh, report, graph=graph,
                   prov=provenance("hmdo template repair", config=vars_json(args), seed=args.seed,
                                   inputs=[args.mesh]))
    h = report["hausdorff_to_input"]
    log.info("wrote %s: valid=%s, %d vertices, Hausdorff mean %.3g m (%.3f%%), max %.3g m, %.1f s", args.out,
             res.valid, len(res.mesh.vertices), h["mean"], h["mean_pct_diag"], h["max"], t_rep)
    if not res.valid:
        log.error("template not valid: %s", "; ".join(res.check.problems))
        return 1
    return 0


def cmd_graph(args: argparse.Namespace) -> int:
    from hmdo_geom.dataset import TemplateLayout
    from hmdo_geom.fileio import atomic_path
    from template_builder.graph import GraphOptions, build_deformation_graph

    layout = TemplateLayout(args.template)
    mesh = _load(layout.mesh)
    g = build_deformation_graph(mesh, GraphOptions(n_nodes=args.graph_nodes, k=args.k, seed=args.seed))
    with atomic_path(layout.graph) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **g.to_npz_dict())
    log.info("wrote %s: %d nodes, %d edges", layout.graph, len(g.nodes), len(g.edges))
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from hmdo_geom.dataset import TemplateLayout
    from template_builder.repair import check_template

    folder = args.template if args.template.is_dir() else None
    path = TemplateLayout(folder).mesh if folder is not None else args.template
    chk = check_template(_load(path), max_faces=args.max_faces)
    out = {"mesh": str(path), **chk.to_dict()}
    if folder is not None and TemplateLayout(folder).graph.is_file():
        from template_builder.graph import DeformationGraph

        g = DeformationGraph.from_npz(TemplateLayout(args.template).graph)
        out["graph"] = {"nodes": len(g.nodes), "edges": len(g.edges), "k": g.k,
                        "matches_mesh": int(len(g.vertex_nodes)) == chk.report.n_vertices}
    if args.json is not None:  # the report into the file, a summary line in the log
        from hmdo_geom.fileio import write_json

        write_json(args.json, out)
        log.info("%s: %s (%s); wrote %s", path, "valid" if chk.valid else "NOT valid",
                 "; ".join(out.get("problems") or []) or "watertight, genus 0", args.json)
    else:
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
    return 0 if chk.valid else 1
