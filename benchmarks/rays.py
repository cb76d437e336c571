"""Ray-casting throughput and render time, measured side by side in one run.

Rows:
- rays/s through ``hmdo_geom.mesh.rays.RayCaster`` against raw Open3D ``RaycastingScene.cast_rays``
  on the same rays (numpy in, numpy out for both); the overhead ratio must stay ≥ 0.9. With a rigid
  pose (rays moved into the body frame) it is compared with the same static cast and with what raw
  Open3D needs for a new pose: moving the mesh and building a new BVH;
- render time per frame of the synthetic rig (10 views) at 512×384 and 2048×1536, against the raw
  ray-cast time of the same primary rays and against the issue's 1 s budget at 512×384.

Usage: ``.venv/bin/python benchmarks/rays.py [--repeats 7] [--kind tiger] [--skip-full]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import open3d as o3d

from hmdo_geom.mesh.rays import RayCaster
from hmdo_geom.synth.dolls import make_doll
from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
from hmdo_geom.synth.rig import make_rig
from hmdo_geom.transforms import rotvec_to_matrix


def interleaved(fns, repeats: int) -> list[float]:
    """Median seconds of each function, run round-robin so machine noise hits all of them alike."""
    for fn in fns:
        fn()  # warm-up
    times = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


def raw_open3d(vertices, faces, origins, dirs, *, rebuild=None):
    """Raw Open3D, numpy in and numpy out; ``rebuild=(R, t)`` moves the mesh and builds a new BVH per call."""
    def scene_of(v):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
        return scene
    fixed = scene_of(vertices)

    def run():
        scene = fixed if rebuild is None else scene_of(vertices @ rebuild[0].T + rebuild[1])
        rays = o3d.core.Tensor(np.concatenate([origins, dirs], axis=1).astype(np.float32))
        r = scene.cast_rays(rays)
        return (r["t_hit"].numpy(), r["geometry_ids"].numpy(), r["primitive_ids"].numpy(),
                r["primitive_uvs"].numpy(), r["primitive_normals"].numpy())
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--kind", default="tiger")
    ap.add_argument("--skip-full", action="store_true", help="skip the 2048×1536 render row")
    args = ap.parse_args()

    doll = make_doll(args.kind)
    rig = make_rig()
    pose = (rotvec_to_matrix(np.array([0.0, 0.0, 0.7])), np.array([0.01, -0.02, 0.0]))
    cams = rig.scaled(0.25)
    rays = [c.pixel_rays(normalize=False) for c in cams]
    origins = np.concatenate([r[0] for r in rays])
    dirs = np.concatenate([r[1] for r in rays])
    n = len(dirs)

    raw = raw_open3d(doll.vertices, doll.faces, origins, dirs)
    caster = RayCaster([doll])
    t_raw, t_ours, t_posed, t_moved = interleaved([
        raw,
        lambda: caster.cast(origins, dirs),
        lambda: caster.cast(origins, dirs, world_from_body={0: pose}),
        raw_open3d(doll.vertices, doll.faces, origins, dirs, rebuild=pose)], args.repeats)
    # a region of interest, as the pose search casts per candidate: few rays, many poses
    roi = np.random.default_rng(0).choice(n, 20000, replace=False)
    o_roi, d_roi = origins[roi], dirs[roi]
    t_roi, t_roi_moved = interleaved([
        lambda: caster.cast(o_roi, d_roi, world_from_body={0: pose}),
        raw_open3d(doll.vertices, doll.faces, o_roi, d_roi, rebuild=pose)], args.repeats * 4)

    rows = [("RayCaster.cast, static", "static mesh", n, t_ours, t_raw),
            ("RayCaster.cast, posed body", "static mesh", n, t_posed, t_raw),
            ("RayCaster.cast, posed body", "mesh moved + BVH rebuilt", n, t_posed, t_moved),
            ("posed body, 20k-ray ROI", "mesh moved + BVH rebuilt", len(roi), t_roi, t_roi_moved)]
    print(f"\nray casting: {args.kind} doll ({doll.n_faces} triangles), {n:,} rays (10 views × 512×384)")
    print(f"{'ours':28s} {'Mrays/s':>8s}   {'raw Open3D on':26s} {'Mrays/s':>8s} {'ratio ours/raw':>15s}")
    for name, base, nr, t, tr in rows:
        print(f"{name:28s} {nr / t / 1e6:8.2f}   {base:26s} {nr / tr / 1e6:8.2f} {tr / t:15.2f}")

    print("\nrender per frame, 10 views (colour + masks + depth + instance, shadows on)")
    print(f"{'resolution':12s} {'render s':>9s} {'raw cast s':>11s} {'render/raw':>11s} {'budget s':>9s} "
          f"{'budget/render':>14s}")
    scales = [0.25] if args.skip_full else [0.25, 1.0]
    for scale in scales:
        renderer = RigRenderer(rig, RenderOptions(scale=scale))
        body = [SceneBody(mesh=doll, world_from_body=pose)]
        reps = args.repeats if scale < 1 else max(1, args.repeats // 2)
        casts = [raw_open3d(doll.vertices, doll.faces, o, d) for o, d in renderer.primary_rays()]
        t_render, t_cast = interleaved([lambda r=renderer, b=body: r.render(b),
                                        lambda c=casts: [f() for f in c]], reps)
        w, h = renderer.cameras[0].size_wh
        budget = f"{1.0:9.2f} {1.0 / t_render:14.2f}" if scale == 0.25 else f"{'–':>9s} {'–':>14s}"
        print(f"{w}×{h:<7d} {t_render:9.3f} {t_cast:11.3f} {t_render / t_cast:11.2f} {budget}")


if __name__ == "__main__":
    main()
