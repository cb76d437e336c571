"""Synthetic RGB-D scans: files and layout, depth accuracy against the truth, noise model, drop-outs."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.fileio import read_image, read_json
from hmdo_geom.synth.dolls import make_doll
from hmdo_geom.synth.scan import ScanOptions, make_table, render_scan, write_scan


@pytest.fixture(scope="module")
def doll():
    return make_doll("tiger", seed=0, target_vertices=6000)


def _backproject(depth, K, cam_from_world):
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    pc = np.stack([x, y, z], axis=1)
    w = np.linalg.inv(cam_from_world)
    return pc @ w[:3, :3].T + w[:3, 3]


def test_written_layout_and_depth_on_surfaces(tmp_path, doll):
    out = write_scan(tmp_path / "scan", doll, ScanOptions(n_frames=3, size_wh=(96, 72)), seed=1)
    intr = read_json(out / "intrinsics.json")
    poses = read_json(out / "poses.json")["frames"]
    assert len(poses) == 3 and intr["depth_scale"] == 5000.0
    d = read_image(out / "depth" / "000001.png", unchanged=True)
    c = read_image(out / "color" / "000001.png")
    assert d.dtype == np.uint16 and d.shape == (72, 96) and c.shape == (72, 96, 3)
    pts = _backproject(d / intr["depth_scale"], np.asarray(intr["K"]), np.asarray(poses[1]["cam_from_world"]))
    assert len(pts) > 0.5 * d.size
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for m in (doll, make_table(0.4)):
        scene.add_triangles(m.vertices.astype(np.float32), m.faces.astype(np.uint32))
    dist = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    # sigma ~ 1.2 mm at 0.5 m (Kinect model): median well under it, nearly all within 5 sigma + quantisation.
    assert np.median(dist) < 0.0015 and np.quantile(dist, 0.99) < 0.008
    # The underside is never seen: no point inside the doll's footprint below the table top.
    assert (pts[:, 2] > -0.021).all()
    # Rerun resumes: nothing is rewritten, files unchanged.
    before = (out / "depth" / "000001.png").stat().st_mtime_ns
    write_scan(out, doll, ScanOptions(n_frames=3, size_wh=(96, 72)), seed=1)
    assert (out / "depth" / "000001.png").stat().st_mtime_ns == before


def test_noise_grows_with_depth_and_grazing_dropouts(doll):
    near = ScanOptions(n_frames=1, size_wh=(64, 48), radius=0.4, speckle_dropout=0.0)
    far = ScanOptions(n_frames=1, size_wh=(64, 48), radius=1.2, speckle_dropout=0.0)
    exact = ScanOptions(n_frames=1, size_wh=(64, 48), radius=1.2, noise_a=0.0, noise_b=0.0, speckle_dropout=0.0)
    (_, fn), (_, ff), (_, fe) = (next(render_scan(doll, o, seed=3)) for o in (near, far, exact))
    ok = (ff.depth > 0) & (fe.depth > 0)
    err_far = np.std((ff.depth - fe.depth)[ok])
    model_far = far.noise_a + far.noise_b * (np.median(fe.depth[ok]) - far.noise_z0) ** 2
    assert 0.7 * model_far < err_far < 1.3 * model_far
    assert model_far > near.noise_a + near.noise_b * (0.4 - 0.4) ** 2
    # Grazing drop-outs: with them disabled (start at 89 deg) more pixels carry depth.
    nodrop = ScanOptions(n_frames=1, size_wh=(64, 48), radius=1.2, noise_a=0.0, noise_b=0.0, speckle_dropout=0.0,
                         grazing_start_deg=87.99)
    _, fnd = next(render_scan(doll, nodrop, seed=3))
    assert (fnd.depth > 0).sum() > (fe.depth > 0).sum()
    assert fn.color.dtype == np.uint8


def test_bad_options():
    with pytest.raises(ValueError, match="n_frames"):
        ScanOptions(n_frames=0)
