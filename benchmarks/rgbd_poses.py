"""RGB-D pose estimation: Open3D's hybrid odometry against ``hmdo template fuse --estimate-poses`` (issue 18).

(1) the five real Kinect frames of ``../shared/data/rgbd/slambook2``: relative pose error of each consecutive
pair against pose.txt (translation mm, rotation deg), for raw ``compute_rgbd_odometry`` (hybrid Jacobian,
default options, identity start) and ours (odometry only; the 5 frames are no loop);
(2) synthetic orbit scans (``hmdo synth scan``, 32 frames 320x240): absolute trajectory error after rigid
alignment, drift at loop closure (motion last → first camera), worst consecutive error, and the fused
surface's mean distance to the true doll, for raw Open3D odometry chained, ours without and with loop closure.

    .venv/bin/python benchmarks/rgbd_poses.py [--scans DIR] [--dolls tiger rat dragon monkey] [--seeds 0 1]

Scans are rendered into ``--scans`` (default /tmp/hmdo_rgbd_scans) when missing. Prints markdown tables.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

K_SLAMBOOK = np.array([[518.0, 0, 325.5], [0, 519.0, 253.5], [0, 0, 1.0]])


def open3d_chain(seq) -> list[np.ndarray]:
    """cam_from_world from raw Open3D hybrid odometry between consecutive frames (default options, identity)."""
    import open3d as o3d

    from template_builder.odometry import chain_poses, pinhole

    reader = frame_reader(seq)
    c0, d0 = reader[0]
    intr = pinhole(seq.K, (d0.shape[1], d0.shape[0]))
    odo = o3d.pipelines.odometry

    def rgbd(c, d):
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(c), o3d.geometry.Image(d), depth_scale=seq.depth_scale, convert_rgb_to_intensity=True)

    prev, motions = rgbd(c0, d0), []
    for i in range(1, len(reader)):
        cur = rgbd(*reader[i])
        ok, T, _ = odo.compute_rgbd_odometry(cur, prev, intr, np.eye(4), odo.RGBDOdometryJacobianFromHybridTerm(),
                                             odo.OdometryOption())
        motions.append(np.asarray(T) if ok else np.eye(4))
        prev = cur
    return chain_poses(motions)


def frame_reader(seq):
    import cv2

    from hmdo_geom.fileio import read_image

    class Reader:
        def __len__(self):
            return len(seq.color_paths)

        def __getitem__(self, i):
            return (np.ascontiguousarray(read_image(seq.color_paths[i])),
                    cv2.imread(str(seq.depth_paths[i]), cv2.IMREAD_UNCHANGED).astype(np.uint16))

    return Reader()


def ours(seq, loop_closure: bool, depth_max: float):
    from template_builder.odometry import PoseOptions, estimate_camera_poses

    return estimate_camera_poses(frame_reader(seq), seq.K, seq.depth_scale, depth_max,
                                 PoseOptions(loop_closure=loop_closure))


def chained(seq, depth_max: float) -> list:
    """The default ``--pose-method chained`` of ``hmdo template fuse --estimate-poses``."""
    from template_builder.fuse import FuseOptions, estimate_poses

    return estimate_poses(seq, FuseOptions(depth_max=depth_max)).cam_from_world


def slambook_table(root: Path) -> None:
    from template_builder.fuse import read_rgbd_folder
    from template_builder.odometry import consecutive_errors

    seq = read_rgbd_folder(root, K=K_SLAMBOOK, depth_scale=1000.0)
    t0 = time.perf_counter()
    raw = open3d_chain(seq)
    t1 = time.perf_counter()
    est = ours(seq, False, 4.0).cam_from_world
    t2 = time.perf_counter()
    ch = chained(seq, 4.0)
    t3 = time.perf_counter()
    true = seq.cam_from_world
    rows = {"Open3D hybrid odometry (default)": (consecutive_errors(raw, true), t1 - t0),
            "ours, chained (default --pose-method)": (consecutive_errors(ch, true), t3 - t2),
            "ours, pose-graph (odometry + coloured ICP, FPFH where poor)": (consecutive_errors(est, true), t2 - t1)}
    n = len(seq.color_paths) - 1
    print("\n### slambook2: relative pose error of consecutive pairs (mm / deg) against pose.txt\n")
    print("| method | " + " | ".join(f"{i + 1}→{i + 2}" for i in range(n)) + " | worst | mean | time s |")
    print("|---" * (n + 4) + "|")
    for name, (e, t) in rows.items():
        cells = [f"{a * 1e3:.1f} / {np.degrees(b):.2f}" for a, b in e]
        print(f"| {name} | " + " | ".join(cells) + f" | {e[:, 0].max() * 1e3:.1f} / {np.degrees(e[:, 1].max()):.2f}"
              f" | {e[:, 0].mean() * 1e3:.1f} / {np.degrees(e[:, 1].mean()):.2f} | {t:.1f} |")


def render(root: Path, doll: str, seed: int) -> Path:
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.scan import ScanOptions, write_scan

    out = root / f"{doll}_s{seed}"
    if not (out / "poses.json").is_file():
        write_scan(out, make_doll(doll, seed=seed, target_vertices=8000), ScanOptions(n_frames=32), seed=seed)
    return out


def fused_distance(seq, cam_from_world, true_world_from_est) -> float:
    from dataclasses import replace

    from hmdo_geom.mesh.io import load_mesh
    from template_builder.fuse import FuseOptions, fuse_rgbd
    from template_builder.report import surface_distances

    s = replace(seq, cam_from_world=cam_from_world)
    res = fuse_rgbd(s, FuseOptions(voxel_size=0.004))
    if res.reason:
        return float("nan")
    T = true_world_from_est
    m = replace(res.mesh, vertices=res.mesh.vertices @ T[:3, :3].T + T[:3, 3])
    doll = load_mesh(Path(seq.color_paths[0]).parents[1] / "truth" / "doll.ply")
    return surface_distances(m, doll, n_samples=20000)["a_to_b_mean"]


def orbit_rows(scan: Path) -> list[tuple]:
    from template_builder.fuse import read_rgbd_folder
    from template_builder.odometry import absolute_trajectory_error, consecutive_errors, loop_drift

    seq = read_rgbd_folder(scan)
    true = seq.cam_from_world
    t0 = time.perf_counter()
    raw = open3d_chain(seq)
    t1 = time.perf_counter()
    est = ours(seq, True, 1.5)
    t2 = time.perf_counter()
    ch = chained(seq, 1.5)
    t3 = time.perf_counter()
    rows = []
    for name, P, t in (("Open3D odometry chained", raw, t1 - t0),
                       ("ours, chained (default --pose-method)", ch, t3 - t2),
                       ("ours, pose-graph without its loops", est.odometry_cam_from_world, t2 - t1),
                       (f"ours, pose-graph ({est.report.get('loop_accepted', 0)} loops)", est.cam_from_world, t2 - t1)):
        ate, T = absolute_trajectory_error(P, true)
        dt, dr = loop_drift(P, true)
        e = consecutive_errors(P, true)
        rows.append((scan.name, name, ate, dt, dr, e[:, 0].max(), np.degrees(e[:, 1].max()),
                     fused_distance(seq, P, T), t))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=Path, default=Path("/tmp/hmdo_rgbd_scans"))
    ap.add_argument("--slambook", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data"
                    / "rgbd" / "slambook2")
    ap.add_argument("--dolls", nargs="+", default=["tiger", "rat", "dragon", "monkey"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    args = ap.parse_args()
    if args.slambook.is_dir():
        slambook_table(args.slambook)
    else:
        print(f"(slambook2 skipped: {args.slambook} absent)")
    print("\n### synthetic orbits (32 frames, 320x240): ATE after alignment, loop drift, worst consecutive error,"
          " fused surface → true doll\n")
    print("| scan | method | ATE mm | drift mm / deg | worst pair mm / deg | fused→doll mean mm | time s |")
    print("|---|---|---|---|---|---|---|")
    for doll in args.dolls:
        for seed in args.seeds:
            for scan, name, ate, dt, dr, wt, wr, fd, t in orbit_rows(render(args.scans, doll, seed)):
                print(f"| {scan} | {name} | {ate * 1e3:.2f} | {dt * 1e3:.2f} / {np.degrees(dr):.2f} | "
                      f"{wt * 1e3:.2f} / {wr:.2f} | {fd * 1e3:.2f} | {t:.1f} |", flush=True)


if __name__ == "__main__":
    main()
