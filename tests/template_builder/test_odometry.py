"""Pose estimation of RGB-D scans: metrics, Open3D's hybrid odometry on real frames, loop closure on an orbit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from template_builder.fuse import FuseOptions, estimate_poses, read_rgbd_folder
from template_builder.odometry import (
    PoseOptions,
    absolute_trajectory_error,
    chain_poses,
    consecutive_errors,
    loop_candidates,
    loop_drift,
    pinhole,
    relative_pose_error,
)


def _pose(rotvec, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), t
    return m


def test_metrics_of_a_perfect_and_a_moved_trajectory():
    true = [_pose([0, 0.2 * i, 0], [0.1 * i, 0, 0.5]) for i in range(6)]
    moved = [p @ _pose([0.1, 0.2, 0.3], [1.0, 2.0, 3.0]) for p in true]  # same trajectory, other world frame
    ate, _ = absolute_trajectory_error(moved, true)
    assert ate < 1e-9
    assert np.abs(consecutive_errors(moved, true)).max() < 1e-9
    assert max(loop_drift(moved, true)) < 1e-9
    t, r = relative_pose_error(_pose([0, 0, 0.01], [0.003, 0, 0]), np.eye(4))
    assert t == pytest.approx(0.003) and r == pytest.approx(0.01)
    motions = [true[i] @ np.linalg.inv(true[i + 1]) for i in range(5)]
    chained = chain_poses(motions)
    assert np.allclose(chained[-1], true[-1] @ np.linalg.inv(true[0]))


def test_loop_candidates_close_an_orbit():
    # 12 cameras 30° apart on a circle, looking at the centre: frames 10 and 11 see what frames 0 and 1 see.
    poses = []
    for i in range(12):
        a = 2 * np.pi * i / 12
        z = -np.array([np.cos(a), np.sin(a), 0.0])  # optical axis towards the centre
        x = np.cross(z, [0, 0, 1.0])
        R = np.stack([x, np.cross(z, x), z])  # rows: camera axes in the world
        poses.append(_pose(Rotation.from_matrix(R).as_rotvec(), -R @ (-0.5 * z)))
    pairs = loop_candidates(poses, PoseOptions(loop_max_angle_deg=65.0, loop_max_per_frame=2, loop_max_pairs=4))
    assert {(11, 0), (11, 1), (10, 0)} <= set(pairs)
    assert all(s - t >= 2 for s, t in pairs) and len(pairs) == 4


def _open3d_hybrid_errors(seq) -> np.ndarray:
    """Raw Open3D: compute_rgbd_odometry, hybrid Jacobian, default options, identity start."""
    import cv2
    import open3d as o3d

    odo = o3d.pipelines.odometry

    def rgbd(i):
        c = cv2.cvtColor(cv2.imread(str(seq.color_paths[i])), cv2.COLOR_BGR2RGB)
        d = cv2.imread(str(seq.depth_paths[i]), cv2.IMREAD_UNCHANGED).astype(np.uint16)
        return o3d.geometry.RGBDImage.create_from_color_and_depth(o3d.geometry.Image(c), o3d.geometry.Image(d),
                                                                  depth_scale=seq.depth_scale)

    imgs = [rgbd(i) for i in range(len(seq.color_paths))]
    intr = pinhole(seq.K, (640, 480))
    motions = []
    for i in range(len(imgs) - 1):
        ok, T, _ = odo.compute_rgbd_odometry(imgs[i + 1], imgs[i], intr, np.eye(4),
                                             odo.RGBDOdometryJacobianFromHybridTerm(), odo.OdometryOption())
        motions.append(np.asarray(T) if ok else np.eye(4))
    return consecutive_errors(chain_poses(motions), seq.cam_from_world)


def test_slambook2_no_worse_than_open3d_hybrid_odometry(shared_data):
    K = np.array([[518.0, 0, 325.5], [0, 519.0, 253.5], [0, 0, 1]])
    seq = read_rgbd_folder(shared_data / "rgbd" / "slambook2", K=K, depth_scale=1000.0)
    ref = _open3d_hybrid_errors(seq)
    est = estimate_poses(seq, FuseOptions(depth_max=4.0, pose_method="pose-graph",
                                          poses=PoseOptions(loop_closure=False)))
    ours = consecutive_errors(est.cam_from_world, seq.cam_from_world)
    # Tolerance 5 mm / 0.2°: pose.txt is itself an estimate (coloured ICP started at it moves 2–3 cm), so
    # differences below that are the reference's noise, not the method's.
    assert ours[:, 0].max() <= ref[:, 0].max() + 0.005
    assert ours[:, 0].mean() <= ref[:, 0].mean() + 0.005
    assert np.degrees(ours[:, 1].max()) <= np.degrees(ref[:, 1].max()) + 0.2


def test_pose_options_are_checked():
    with pytest.raises(ValueError, match="icp_scales"):
        PoseOptions(icp_scales=(2.0, 1.0), icp_iterations=(10,))
    with pytest.raises(ValueError, match="loop_min_gap"):
        PoseOptions(loop_min_gap=1)


def test_ransac_rigid_recovers_a_motion_among_outliers_and_repeats():
    from template_builder.odometry import ransac_rigid

    rng = np.random.default_rng(3)
    p = rng.uniform(-0.1, 0.1, size=(300, 3))
    T = _pose([0.3, -0.2, 0.5], [0.05, -0.02, 0.1])
    q = p @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.0005, size=p.shape)
    q[:180] = rng.uniform(-0.2, 0.2, size=(180, 3))  # 60 % wrong matches
    est, n_in = ransac_rigid(p, q, 0.002, seed=0)
    t, r = relative_pose_error(est, T)
    assert t < 0.001 and np.degrees(r) < 0.2 and 110 <= n_in <= 125
    again, _ = ransac_rigid(p, q, 0.002, seed=0)
    assert np.array_equal(est, again)
    assert ransac_rigid(p[:2], q[:2], 0.002)[0] is None


def test_pose_graph_repeats_itself(tmp_path):
    """Same frames twice → the same poses: the FPFH RANSAC is seeded and single-threaded, candidates are tried
    in a fixed order (a set's order changed with the interpreter's string hashing). The global guess is
    forced on every pair so that the formerly unrepeatable step runs."""
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.scan import ScanOptions, write_scan

    write_scan(tmp_path / "scan", make_doll("pig", seed=0, target_vertices=6000),
               ScanOptions(n_frames=8, n_turns=0.4, size_wh=(160, 120)), seed=0)
    seq = read_rgbd_folder(tmp_path / "scan")
    opts = FuseOptions(pose_method="pose-graph", poses=PoseOptions(global_below_fitness=1.01))
    a, b = estimate_poses(seq, opts), estimate_poses(seq, opts)
    assert a.report["loop_candidates"] > 0
    assert a.report == b.report
    assert np.abs(np.array(a.cam_from_world) - np.array(b.cam_from_world)).max() < 1e-9
