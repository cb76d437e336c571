"""Template-builder benchmark: repair of the shared meshes side by side with MeshFix, and synthetic scans.

Run: ``.venv/bin/python benchmarks/template.py [--meshes-only | --dolls-only] [--dolls tiger,pig] [--frames 32]``
or ``.venv/bin/python benchmarks/template.py --multipart [--seeds 0,1,2,100,101,102,103,104] [--kinds car,snowman]``

Table 1 (every mesh in ../shared/data/meshes): topology in → out, validity, Hausdorff to the input
(symmetric mean, input→output mean, max; % of the bounding-box diagonal) and time, for
``template_builder.repair.repair_mesh`` and for MeshFix (``pymeshfix``, benchmark-only peer) in the
same run. MeshFix output is judged by the same checker (``check_template``).

Table 2 (synthetic scans of the dolls): scan → fuse (true poses, and estimated poses) → repair;
mean/max distance of the template to the true doll (mm), fusion time per frame, repair time.

Table 3 (``--multipart`` only: models of touching / interpenetrating primitives,
``template_builder.primitives``, one row per shape and seed): the old path (``parts="largest"``: keep
the largest shell) and the new one (``parts="auto"``: the union of the touching shells), each with the
mean distance in both directions and the Hausdorff distance to the *visible* input (the union's
boundary; % of the diagonal), the plain symmetric distance to the raw input (buried faces included),
genus, thinnest part, voxel, wall and CPU seconds. Seeds 0–2 were looked at while tuning; 100–104 were
held out.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hmdo_geom.mesh.io import load_mesh  # noqa: E402
from hmdo_geom.mesh.topology import topology_report  # noqa: E402
from hmdo_geom.mesh.trimesh import TriMesh  # noqa: E402
from template_builder.repair import RepairOptions, check_template, repair_mesh  # noqa: E402
from template_builder.report import surface_distances  # noqa: E402

MESHES = ROOT.parent / "shared" / "data" / "meshes"


def _topo(r) -> str:
    g = "-" if r.genus is None else str(r.genus)
    return f"c{r.n_components} h{r.n_boundary_loops} nm{r.n_nonmanifold_edges} g{g}"


def _meshfix(mesh: TriMesh) -> tuple[TriMesh | None, float, str]:
    try:
        import pymeshfix
    except ImportError:
        return None, 0.0, "pymeshfix not installed"
    t = time.perf_counter()
    mf = pymeshfix.MeshFix(mesh.vertices.copy(), mesh.faces.astype(np.int32))
    mf.repair()
    dt = time.perf_counter() - t
    return TriMesh(vertices=np.asarray(mf.points, dtype=np.float64), faces=np.asarray(mf.faces, dtype=np.int64)), dt, ""


def mesh_table() -> None:
    files = sorted(p for p in MESHES.iterdir() if p.suffix.lower() in (".off", ".ply", ".obj"))
    print("\n## Repair of ../shared/data/meshes (ours vs MeshFix, same run, same checker)\n")
    print("| mesh | V in | topology in | tool | valid | topology out | V out | H mean % | in→out mean % "
          "| H max % | moved (volumetric) | time s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for p in files:
        mesh = load_mesh(p)
        rin = topology_report(mesh)
        diag = rin.bbox_diagonal
        t = time.perf_counter()
        res = repair_mesh(mesh, RepairOptions())
        dt = time.perf_counter() - t
        rows = [("ours", res.mesh, res.check, dt, res.volumetric)]
        mf, dt_mf, why = _meshfix(mesh)
        if mf is not None and len(mf.faces):
            rows.append(("MeshFix", mf, check_template(mf), dt_mf, None))
        for tool, out, chk, sec, vol in rows:
            d = surface_distances(out, mesh, n_samples=30000)
            moved = "-" if not vol else (f"r={vol['closing_radius_voxels']}vx, "
                                         f"mean {100 * vol['moved_mean'] / diag:.2f}% "
                                         f"max {100 * vol['moved_max'] / diag:.1f}%")
            print(f"| {p.name} | {rin.n_vertices} | {_topo(rin)} | {tool} | {'yes' if chk.valid else 'NO'} "
                  f"| {_topo(chk.report)} | {chk.report.n_vertices} | {100 * d['mean'] / diag:.3f} "
                  f"| {100 * d['b_to_a_mean'] / diag:.3f} | {100 * d['max'] / diag:.2f} | {moved} | {sec:.2f} |",
                  flush=True)
            if not chk.valid:
                print(f"|  |  |  | ↳ {tool} problems: {'; '.join(chk.problems)[:150]} |||||||||")
        if mf is None:
            print(f"| {p.name} | | | MeshFix | {why} |||||||||")


def doll_table(kinds: list[str], frames: int) -> None:
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.scan import ScanOptions, write_scan
    from template_builder.fuse import FuseOptions, fuse_rgbd, read_rgbd_folder

    print(f"\n## Synthetic scans ({frames} frames 320x240) → fuse → repair, distance to the true doll\n")
    print("| doll | poses | fuse s/frame | pose est. s | fused V | repair s | valid | template V "
          "| mean mm | template→truth mm | max mm |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for kind in kinds:
        doll = make_doll(kind, seed=0, target_vertices=9000)
        with tempfile.TemporaryDirectory() as tmp:
            write_scan(Path(tmp) / "scan", doll, ScanOptions(n_frames=frames), seed=0)
            seq = read_rgbd_folder(Path(tmp) / "scan")
            for use in (True, False):
                fr = fuse_rgbd(seq, FuseOptions(use_poses=use))
                if fr.reason:
                    print(f"| {kind} | {fr.pose_source} | fusion failed: {fr.reason} ||||||||")
                    continue
                fused = fr.mesh
                if not use:  # estimated world = first camera: express in the doll frame to compare
                    w = np.linalg.inv(seq.cam_from_world[0])
                    fused = replace(fused, vertices=fused.vertices @ w[:3, :3].T + w[:3, 3])
                t = time.perf_counter()
                res = repair_mesh(fused, RepairOptions())
                dt = time.perf_counter() - t
                d = surface_distances(res.mesh, doll, n_samples=30000)
                print(f"| {kind} | {fr.pose_source} | {fr.timings_s['per_frame']:.3f} | {fr.timings_s['poses']:.1f} "
                      f"| {len(fr.mesh.vertices)} | {dt:.1f} | {'yes' if res.valid else 'NO'} "
                      f"| {len(res.mesh.vertices)} "
                      f"| {1000 * d['mean']:.2f} | {1000 * d['a_to_b_mean']:.2f} | {1000 * d['max']:.1f} |", flush=True)


def multipart_table(kinds: list[str], seeds: list[int], held_out: set[int]) -> None:
    from template_builder.primitives import multipart_model
    from template_builder.union import visible_surface_distances

    print("\n## Multi-part models: old path (largest shell) vs union (% of the bounding-box diagonal)\n")
    print("| shape | seed | parts | path | valid | genus | visible in→out mean | visible out→in mean "
          "| visible Hausdorff | raw mean | raw Hausdorff | thinnest mm | voxel mm | closing r | wall s | CPU s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    stats: dict[str, list[float]] = {}
    for kind in kinds:
        for seed in seeds:
            mesh = multipart_model(kind, seed)
            rin = topology_report(mesh)
            diag = rin.bbox_diagonal
            for mode in ("largest", "auto"):
                t, c = time.perf_counter(), time.process_time()
                res = repair_mesh(mesh, RepairOptions(parts=mode))
                dt, dc = time.perf_counter() - t, time.process_time() - c
                dv = visible_surface_distances(res.mesh, mesh, n_samples=30000)
                d = surface_distances(res.mesh, mesh, n_samples=30000)
                vol = res.volumetric or {}
                pct = {k: 100 * x / diag for k, x in (("io", dv["in_to_out_mean"]), ("oi", dv["out_to_in_mean"]),
                                                       ("vh", dv["max"]), ("rm", d["mean"]), ("rh", d["max"]))}
                stats.setdefault(f"{kind} {mode}", []).append(max(pct["io"], pct["oi"]))
                thin = f"{1000 * vol['thickness_min']:.1f}" if "thickness_min" in vol else "-"
                vox = f"{1000 * vol['voxel_size']:.2f}" if "voxel_size" in vol else "-"
                print(f"| {kind} | {seed}{' (held out)' if seed in held_out else ''} | {rin.n_components} "
                      f"| {'old: largest' if mode == 'largest' else vol.get('path', 'surface')} "
                      f"| {'yes' if res.valid else 'NO'} | {res.output_report.genus} "
                      f"| {pct['io']:.2f} | {pct['oi']:.2f} "
                      f"| {pct['vh']:.2f} | {pct['rm']:.2f} | {pct['rh']:.2f} | {thin} | {vox} "
                      f"| {vol.get('closing_radius_voxels', '-')} | {dt:.1f} | {dc:.1f} |", flush=True)
    print("\nSpread over seeds of the larger of the two visible means (% diag): "
          + "; ".join(f"{k}: median {np.median(x):.2f}, min {min(x):.2f}, max {max(x):.2f}" for k, x in stats.items()))


def main() -> int:
    from hmdo_geom.synth.dolls import DOLL_KINDS

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--meshes-only", action="store_true")
    ap.add_argument("--dolls-only", action="store_true")
    ap.add_argument("--dolls", default=",".join(DOLL_KINDS), help="comma-separated doll kinds")
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=32)
    ap.add_argument("--multipart", action="store_true", help="only the multi-part table (old path vs union)")
    ap.add_argument("--kinds", default="car,snowman,chair,plate", help="multi-part shapes, comma-separated")
    ap.add_argument("--seeds", default="0,1,2,100,101,102,103,104", help="multi-part seeds (100+: held out)")
    a = ap.parse_args()
    if a.multipart:
        seeds = [int(x) for x in a.seeds.split(",") if x]
        multipart_table([k for k in a.kinds.split(",") if k], seeds, {s for s in seeds if s >= 100})
        return 0
    if not a.dolls_only:
        mesh_table()
    if not a.meshes_only:
        doll_table([k for k in a.dolls.split(",") if k], a.frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
