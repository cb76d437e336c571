"""Ray-casting throughput and render time, measured side by side in one run.

Rows:
- rays/s through ``hmdo_geom.mesh.rays.RayCaster`` against raw Open3D ``RaycastingScene.cast_rays``
  on the same rays (numpy in, numpy out for both), static and with a rigid pose (rays moved into the
  body frame); the overhead ratio must stay ≥ 0.9;
- render time per frame of the synthetic rig (10 views) at 512×384 and 2048×1536, against the raw
  ray-cast time of the same primary rays and against the issue's 1 s budget at 512×384.

Usage: ``.venv/bin/python benchmarks/rays.py [--repeats 5] [--kind tiger] [--skip-full]``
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


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def raw_open3d(vertices, faces, origins, dirs):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))

    def run():
        rays = o3d.core.Tensor(np.concatenate([origins, dirs], axis=1).astype(np.float32))
        r = scene.cast_rays(rays)
        return (r["t_hit"].numpy(), r["geometry_ids"].numpy(), r["primitive_ids"].numpy(),
                r["primitive_uvs"].numpy(), r["primitive_normals"].numpy())
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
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
    t_raw = timed(raw, args.repeats)
    t_ours = timed(lambda: caster.cast(origins, dirs), args.repeats)
    t_posed = timed(lambda: caster.cast(origins, dirs, world_from_body={0: pose}), args.repeats)
    t_raw2 = timed(raw, args.repeats)  # raw again, after ours, to expose drift on a noisy machine
    t_raw = min(t_raw, t_raw2)

    rows = [("RayCaster.cast, static", n, t_ours, t_raw), ("RayCaster.cast, posed body", n, t_posed, t_raw)]
    print(f"\nray casting: {args.kind} doll ({doll.n_faces} triangles), {n:,} rays (10 views × 512×384)")
    print(f"{'what':34s} {'Mrays/s':>9s} {'raw Open3D Mrays/s':>19s} {'ratio ours/raw':>15s}")
    for name, nr, t, tr in rows:
        print(f"{name:34s} {nr / t / 1e6:9.2f} {nr / tr / 1e6:19.2f} {tr / t:15.2f}")

    print("\nrender per frame, 10 views (colour + masks + depth + instance, shadows on)")
    print(f"{'resolution':12s} {'render s':>9s} {'raw cast s':>11s} {'render/raw':>11s} {'budget s':>9s} "
          f"{'budget/render':>14s}")
    scales = [0.25] if args.skip_full else [0.25, 1.0]
    for scale in scales:
        renderer = RigRenderer(rig, RenderOptions(scale=scale))
        body = [SceneBody(mesh=doll, world_from_body=pose)]
        reps = args.repeats if scale < 1 else max(1, args.repeats // 2)
        t_render = timed(lambda r=renderer, b=body: r.render(b), reps)
        casts = [raw_open3d(doll.vertices, doll.faces, o, d) for o, d in renderer.primary_rays()]
        t_cast = timed(lambda c=casts: [f() for f in c], reps)
        w, h = renderer.cameras[0].size_wh
        budget = 1.0 if scale == 0.25 else float("nan")
        print(f"{w}×{h:<7d} {t_render:9.3f} {t_cast:11.3f} {t_render / t_cast:11.2f} {budget:9.2f} "
              f"{budget / t_render:14.2f}")


if __name__ == "__main__":
    main()
