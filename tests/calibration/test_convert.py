"""rig.json ↔ EasyMocap ↔ COLMAP text round trips, and COLMAP's own reading of what is written."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calibration.convert import read_colmap_text, read_easymocap, write_colmap_text, write_easymocap
from hmdo_geom.rig import Rig, load_rig, save_rig
from hmdo_geom.synth.rig import SynthRigOptions, make_rig


def _rig(k3: bool = False) -> Rig:
    rig = make_rig(SynthRigOptions(n_cameras=4, size_wh=(640, 480)), seed=3)
    if k3:
        cams = [replace(c, dist=np.array([*c.dist[:4], 0.01 * (i + 1), 0.002, 0, 0])) for i, c in enumerate(rig)]
        rig = Rig(cameras=tuple(cams), name=rig.name)
    return rig


def _assert_same(a: Rig, b: Rig, ndist: int | None = None):
    assert a.names == b.names
    for ca, cb in zip(a, b, strict=True):
        assert ca.size_wh == cb.size_wh
        np.testing.assert_allclose(ca.K, cb.K, atol=1e-9)
        np.testing.assert_allclose(ca.R, cb.R, atol=1e-12)
        np.testing.assert_allclose(ca.t, cb.t, atol=1e-12)
        n = ndist or max(ca.dist.size, cb.dist.size)
        da, db = (np.pad(c.dist, (0, 12 - c.dist.size))[:n] for c in (ca, cb))
        np.testing.assert_allclose(da, db, atol=1e-15)


def test_easymocap_roundtrip(tmp_path):
    rig = _rig()
    save_rig(tmp_path / "rig.json", rig)
    intri, extri = write_easymocap(tmp_path / "em", load_rig(tmp_path / "rig.json"))
    back = read_easymocap(intri, extri)
    _assert_same(rig, back)
    with pytest.raises(FileNotFoundError):
        read_easymocap(tmp_path / "em" / "nope.yml", extri)


def test_colmap_roundtrip_and_model_choice(tmp_path):
    for k3 in (False, True):
        rig = _rig(k3)
        out = write_colmap_text(tmp_path / f"colmap{k3}", rig)
        assert ("FULL_OPENCV" in (out / "cameras.txt").read_text()) == k3
        back = read_colmap_text(out)
        _assert_same(rig, back, ndist=8 if k3 else 4)


def test_colmap_text_read_by_pycolmap_projects_like_us(tmp_path):
    """pycolmap reads the model; its projection equals ours + 0.5 px (pixel-corner origin); rig poses agree."""
    pycolmap = pytest.importorskip("pycolmap")
    rig = _rig(k3=True)
    rec = pycolmap.Reconstruction(str(write_colmap_text(tmp_path / "c", rig)))
    assert rec.num_rigs() == 1 and rec.num_frames() == 1 and rec.num_images() == len(rig)
    X = np.random.default_rng(0).uniform(-0.1, 0.1, (20, 3)) + [0, 0, 0.15]
    for iid, im in rec.images.items():
        cam = rig[iid - 1]
        ours, _ = cam.project(X)
        theirs = np.array([rec.cameras[im.camera_id].img_from_cam(im.cam_from_world() * x) for x in X])
        np.testing.assert_allclose(theirs - 0.5, ours, atol=1e-6)
        c = rec.frames[1].rig_from_world
        assert np.allclose(c.rotation.matrix(), rig[0].R, atol=1e-9)


def test_easymocap_to_colmap_chain(tmp_path):
    rig = _rig()
    intri, extri = write_easymocap(tmp_path / "em", rig)
    back = read_colmap_text(write_colmap_text(tmp_path / "c", read_easymocap(intri, extri)))
    _assert_same(rig, back, ndist=4)


def test_colmap_refuses_skew(tmp_path):
    rig = _rig()
    K = rig[0].K.copy()
    K[0, 1] = 0.5
    bad = Rig(cameras=(replace(rig[0], K=K),) + rig.cameras[1:])
    with pytest.raises(ValueError, match="skew"):
        write_colmap_text(tmp_path / "c", bad)
