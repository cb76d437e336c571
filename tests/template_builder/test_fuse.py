"""Fusion of synthetic scans (true and estimated poses) and of the real slambook2 Kinect frames."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hmdo_geom.synth.dolls import make_doll
from hmdo_geom.synth.scan import ScanOptions, write_scan
from template_builder.fuse import FuseOptions, fuse_rgbd, read_rgbd_folder
from template_builder.report import surface_distances


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    doll = make_doll("pig", seed=0, target_vertices=6000)
    out = tmp_path_factory.mktemp("scan")
    write_scan(out, doll, ScanOptions(n_frames=32, size_wh=(160, 120)), seed=0)
    return out, doll


def test_fuse_with_true_poses_matches_the_doll(scan):
    root, doll = scan
    seq = read_rgbd_folder(root)
    assert seq.cam_from_world is not None and len(seq.color_paths) == 32
    res = fuse_rgbd(seq, FuseOptions(voxel_size=0.004))
    assert not res.reason and res.pose_source == "given"
    assert res.plane is not None and abs(res.plane[2]) > 0.99  # the table, z = 0, normal up
    assert abs(res.plane[3]) < 0.003
    d = surface_distances(res.mesh, doll, n_samples=20000)
    # Coarse fused surface (open underside, TSDF smoothing): fused points lie on the doll.
    assert d["a_to_b_mean"] < 0.002
    assert res.mesh.vertex_colors is not None
    assert res.timings_s["per_frame"] > 0


def test_fuse_with_estimated_poses(scan):
    root, doll = scan
    seq = read_rgbd_folder(root)
    res = fuse_rgbd(seq, FuseOptions(voxel_size=0.004, use_poses=False))
    assert res.pose_source == "estimated" and not res.reason
    true = seq.cam_from_world
    # Estimated world = first camera: compare relative motions with the truth.
    err = [np.linalg.norm(np.linalg.inv(p)[:3, 3] - (true[0] @ np.linalg.inv(t))[:3, 3])
           for p, t in zip(res.cam_from_world, true, strict=True)]
    # Chained odometry drifts (no loop closure): the first step is accurate, the whole orbit within 15 cm.
    assert err[1] < 0.03 and max(err) < 0.15
    w = np.linalg.inv(true[0])
    m = replace(res.mesh, vertices=res.mesh.vertices @ w[:3, :3].T + w[:3, 3])
    assert surface_distances(m, doll, n_samples=20000)["a_to_b_mean"] < 0.005


@pytest.mark.parametrize("use_poses", [True, False])
def test_slambook2_kinect_frames_fuse(shared_data, use_poses):
    K = np.array([[518.0, 0, 325.5], [0, 519.0, 253.5], [0, 0, 1]])
    seq = read_rgbd_folder(shared_data / "rgbd" / "slambook2", K=K, depth_scale=1000.0)
    assert seq.cam_from_world is not None and len(seq.color_paths) == 5
    res = fuse_rgbd(seq, FuseOptions(voxel_size=0.02, depth_max=4.0, weight_threshold=1.0, use_poses=use_poses,
                                     remove_plane=False, block_count=20000))
    assert not res.reason, res.reason
    assert len(res.mesh.faces) > 1000


def test_bad_folder(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_rgbd_folder(tmp_path / "missing")
    (tmp_path / "color").mkdir()
    (tmp_path / "depth").mkdir()
    with pytest.raises(ValueError, match="frames"):
        read_rgbd_folder(tmp_path)


def test_fused_and_repaired_template_is_within_2mm_of_the_doll(scan):
    from template_builder.repair import RepairOptions, repair_mesh

    root, doll = scan
    res = fuse_rgbd(read_rgbd_folder(root), FuseOptions(voxel_size=0.004))
    rep = repair_mesh(res.mesh, RepairOptions(target_vertices=4000, voxel_resolution=96))
    assert rep.valid, rep.check.problems
    assert surface_distances(rep.mesh, doll, n_samples=20000)["mean"] < 0.002
