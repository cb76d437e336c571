"""Template-builder benchmark: repair of the shared meshes side by side with MeshFix, and synthetic scans.

Run: ``.venv/bin/python benchmarks/template.py [--meshes-only | --dolls-only] [--dolls tiger,pig] [--frames 32]``

Table 1 (every mesh in ../shared/data/meshes): topology in → out, validity, Hausdorff to the input
(symmetric mean, input→output mean, max; % of the bounding-box diagonal) and time, for
``template_builder.repair.repair_mesh`` and for MeshFix (``pymeshfix``, benchmark-only peer) in the
same run. MeshFix output is judged by the same checker (``check_template``).

Table 2 (synthetic scans of the dolls): scan → fuse (true poses, and estimated poses) → repair;
mean/max distance of the template to the true doll (mm), fusion time per frame, repair time.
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


def main() -> int:
    from hmdo_geom.synth.dolls import DOLL_KINDS

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--meshes-only", action="store_true")
    ap.add_argument("--dolls-only", action="store_true")
    ap.add_argument("--dolls", default=",".join(DOLL_KINDS), help="comma-separated doll kinds")
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=32)
    a = ap.parse_args()
    if not a.dolls_only:
        mesh_table()
    if not a.meshes_only:
        doll_table([k for k in a.dolls.split(",") if k], a.frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
