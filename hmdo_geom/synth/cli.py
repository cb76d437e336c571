"""``hmdo synth …``: the synthetic world from the shell (rig, doll, render)."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("hmdo.synth")

#: Modules adding ``hmdo synth`` subcommands through ``register_synth(subparsers)`` (hands and
#: sequences, scans, calibration boards); missing ones are skipped.
SYNTH_EXTENSIONS = ("hmdo_geom.synth.hand_cli", "hmdo_geom.synth.scan_cli", "hmdo_geom.synth.board_cli")


def register(groups: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command, add_deprecated_alias, add_group, add_n_frames_argument
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions
    from hmdo_geom.synth.session import SynthSessionOptions

    sub = add_group(groups, "synth", help="the synthetic capture world (rig, dolls, renders)",
                    description="The synthetic capture world: ground truth for tests, benchmarks "
                                          "and the demo.",
                    examples=[
                        "hmdo synth rig --out rig.json",
                        "hmdo synth doll --kind tiger --out tiger.ply",
                        "hmdo synth render --rig rig.json --doll tiger.ply --out session",
                    ])

    p = add_command(sub, "rig", cmd_rig, help="write the paper's 10-camera rig (2048×1536, 8 mm lenses) as rig.json",
                    example="hmdo synth rig --out rig.json --cameras 10 --size-px 2048 1536 --radius-m 0.7 0.8 "
                            "--seed 0")
    rig = SynthRigOptions()
    p.add_argument("--out", required=True, type=Path, help="rig.json to write")
    p.add_argument("--cameras", type=int, default=rig.n_cameras, help="number of cameras")
    p.add_argument("--size-px", type=int, nargs=2, default=rig.size_wh, metavar=("W", "H"), help="image size, pixels")
    add_deprecated_alias(p, "--size", "--size-px", dest="size_px", type=int, nargs=2)
    p.add_argument("--radius-m", type=float, nargs=2, default=rig.radius_range, metavar=("MIN", "MAX"),
                   help="camera distance from the workspace centre, metres")
    add_deprecated_alias(p, "--radius", "--radius-m", dest="radius_m", type=float, nargs=2)
    p.add_argument("--no-distortion", action="store_true", help="ideal pinhole lenses")
    p.add_argument("--seed", type=int, default=0)

    p = add_command(sub, "doll", cmd_doll, help="write one of the 12 procedural zodiac doll templates (PLY)",
                    example="hmdo synth doll --kind tiger --out tiger.ply --vertices 8000")
    p.add_argument("--kind", required=True, help="rat, ox, tiger, rabbit, dragon, snake, horse, goat, monkey, "
                                                 "rooster, dog or pig")
    p.add_argument("--out", required=True, type=Path, help="mesh file to write (.ply, .obj or .off)")
    p.add_argument("--vertices", type=int, default=doll_vertices_default(),
                   help="target vertex count, 6,000–12,500 (the paper's templates: 6,000–13,000 vertices, "
                        "at most 25,000 faces)")
    p.add_argument("--seed", type=int, default=0)

    p = add_command(sub, "render", cmd_render,
                    help="render a synthetic capture session (images, background plates, truth masks, depth)",
                    example="hmdo synth render --rig rig.json --kind tiger --n-frames 3 --noise-dn 2 --out session")
    p.add_argument("--rig", required=True, type=Path, help="rig.json (full resolution)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--doll", type=Path, help="object mesh in its own frame (base at the origin, +z up)")
    src.add_argument("--kind", help="a doll kind generated on the fly (see `hmdo synth doll`)")
    p.add_argument("--out", required=True, type=Path, help="session folder (complete frames are kept: resume)")
    sess, render = SynthSessionOptions(), RenderOptions()
    add_n_frames_argument(p, default=sess.n_frames, help="number of frames of synthetic rigid motion")
    p.add_argument("--fps", type=float, default=sess.fps)
    p.add_argument("--scale", type=float, default=render.scale, help="image scale (0.25: 2048×1536 → 512×384)")
    p.add_argument("--noise-dn", type=float, default=render.noise_sigma, help="sensor read noise, 8-bit DN")
    add_deprecated_alias(p, "--noise", "--noise-dn", dest="noise_dn", type=float)
    p.add_argument("--no-shadows", action="store_true")
    p.add_argument("--seed", type=int, default=render.seed, help="motion and noise seed")

    import importlib

    from hmdo_geom.cli import module_exists

    for name in SYNTH_EXTENSIONS:
        if module_exists(name):
            importlib.import_module(name).register_synth(sub)


def doll_vertices_default() -> int:
    """:func:`hmdo_geom.synth.dolls.make_doll`'s own ``target_vertices``."""
    import inspect

    from hmdo_geom.synth.dolls import make_doll

    return inspect.signature(make_doll).parameters["target_vertices"].default


def cmd_rig(args: argparse.Namespace) -> int:
    from hmdo_geom.rig import save_rig
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig, workspace_points

    opts = SynthRigOptions(n_cameras=args.cameras, size_wh=tuple(args.size_px), radius_range=tuple(args.radius_m),
                           distortion=not args.no_distortion)
    rig = make_rig(opts, seed=args.seed)
    seen = rig.visible(workspace_points(opts)).all(axis=1)
    for cam, ok in zip(rig, seen, strict=True):
        if not ok:
            log.warning("%s does not see the whole %.0f cm workspace", cam.name, opts.workspace_diameter * 100)
    save_rig(args.out, rig)
    log.info("wrote %s: %d cameras, %d×%d, f≈%.0f px, %d/%d see the whole workspace", args.out, len(rig),
             *opts.size_wh, opts.focal_px, int(seen.sum()), len(rig))
    return 0


def _make_doll(kind: str, vertices: int, seed: int):
    from hmdo_geom.synth.dolls import make_doll

    return make_doll(kind, seed=seed, target_vertices=vertices)


def cmd_doll(args: argparse.Namespace) -> int:
    from hmdo_geom.mesh.io import save_mesh
    from hmdo_geom.mesh.topology import topology_report

    t0 = time.perf_counter()
    mesh = _make_doll(args.kind, args.vertices, args.seed)
    rep = topology_report(mesh)
    save_mesh(args.out, mesh)
    ext = np.subtract(rep.bbox_max, rep.bbox_min)
    log.info("wrote %s: %s, %d vertices, %d faces, %.1f×%.1f×%.1f cm, watertight=%s genus=%s (%.1f s)",
             args.out, args.kind, rep.n_vertices, rep.n_faces, *(100 * ext), rep.is_watertight, rep.genus,
             time.perf_counter() - t0)
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.fileio import atomic_write_text, write_json, write_png
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.session import SynthSessionOptions, write_synth_session
    from hmdo_geom.viz import contact_sheet, overlay_masks

    rig = load_rig(args.rig)
    if args.doll is not None:
        obj, name = load_mesh(args.doll), args.doll.stem
    else:
        obj, name = _make_doll(args.kind, doll_vertices_default(), args.seed), args.kind
    opts = SynthSessionOptions(n_frames=args.n_frames, fps=args.fps,
                               render=RenderOptions(scale=args.scale, noise_sigma=args.noise_dn,
                                                    shadows=not args.no_shadows, seed=args.seed))
    with tqdm(total=args.n_frames, desc="render", unit="frame", disable=args.n_frames < 2) as bar:
        res = write_synth_session(args.out, rig, obj, options=opts, seed=args.seed, object_name=name,
                                  progress=lambda done, total: bar.update(done - bar.n))
    if res.skipped:
        log.info("resumed: %d frames were already complete", len(res.skipped))
    views = res.last_views
    if views is None:
        log.info("%s: all %d frames were already complete; nothing rendered", args.out, len(res.skipped))
    else:
        tiles = [overlay_masks(v.color, [v.object_mask], [(0, 255, 120)], alpha=0.0) for v in views]
        write_png(args.out / "contact_sheet.png", contact_sheet(tiles, [v.camera for v in views]))
        per_view = {v.camera: {"object_pixels": int(v.object_mask.sum()),
                               "object_bbox_px": _bbox(v.object_mask)} for v in views}
        n = len(res.rendered)
        report = {
            "object": name, "frames_rendered": res.rendered, "frames_skipped": res.skipped,
            "image_size_wh": list(views[0].color.shape[1::-1]), "cameras": len(views),
            "render_seconds_per_frame": res.render_seconds / n, "write_seconds_per_frame": res.write_seconds / n,
            "last_frame_views": per_view}
        write_json(args.out / "render_report.json", report)
        atomic_write_text(args.out / "report.md", _report_markdown(report, rig, obj))
        hidden = [c for c, d in per_view.items() if d["object_pixels"] == 0]
        if hidden:
            log.warning("the object is not visible in %s", ", ".join(hidden))
        log.info("wrote %s: %d frames × %d views at %d×%d, %.2f s render per frame; contact sheet %s",
                 args.out, n, len(views), views[0].color.shape[1], views[0].color.shape[0],
                 res.render_seconds / n, args.out / "contact_sheet.png")
    return 0


def _bbox(mask) -> list[int] | None:
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return None
    return [int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])]


def _report_markdown(report: dict, rig, obj) -> str:
    from hmdo_geom.mesh.topology import topology_report

    topo = topology_report(obj)
    ext = 100 * np.subtract(topo.bbox_max, topo.bbox_min)
    lines = [
        f"# Synthetic session: {report['object']}",
        "",
        f"- rig `{rig.name}`: {len(rig)} cameras at {rig[0].size_wh[0]}×{rig[0].size_wh[1]}, "
        f"f ≈ {rig[0].K[0, 0]:.0f} px, {min(map(float, _radii(rig))):.2f}–{max(map(float, _radii(rig))):.2f} m "
        "from the workspace centre",
        f"- object: {topo.n_vertices} vertices, {topo.n_faces} faces, {ext[0]:.1f}×{ext[1]:.1f}×{ext[2]:.1f} cm, "
        f"watertight {topo.is_watertight}, genus {topo.genus}, {topo.n_components} component(s)",
        f"- images: {report['cameras']} views at {report['image_size_wh'][0]}×{report['image_size_wh'][1]}, "
        f"frames rendered now {len(report['frames_rendered'])}, "
        f"kept from an earlier run {len(report['frames_skipped'])}",
        f"- render {report['render_seconds_per_frame']:.2f} s per frame (10 views), "
        f"writing {report['write_seconds_per_frame']:.2f} s per frame",
        "",
        "| camera | object pixels | object bbox (x0, y0, x1, y1) |",
        "|---|---:|---|",
    ]
    for cam, d in report["last_frame_views"].items():
        lines.append(f"| {cam} | {d['object_pixels']} | {d['object_bbox_px']} |")
    lines += ["", "Contact sheet: `contact_sheet.png` (object mask outlined in green).", ""]
    return "\n".join(lines)


def _radii(rig):
    c = np.asarray(rig.metadata.get("options", {}).get("workspace_center", (0.0, 0.0, 0.15)))
    return np.linalg.norm(rig.centers - c, axis=1)
