"""``hmdo object segment`` / ``train-segmenter`` and the session driver: outputs, resume, exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hmdo_geom.cli import main
from hmdo_geom.dataset import MASK_OBJECT, MASK_OCCLUDER, SessionManifest, decode_mask, write_session_manifest
from hmdo_geom.fileio import read_image, write_png
from hmdo_geom.frame_range import FrameRange
from hmdo_geom.mesh.io import save_mesh
from hmdo_geom.segment.classical import iou
from hmdo_geom.segment.session import frame_indices, segment_session


@pytest.fixture()
def session(tiny_scene, tmp_path):
    """A 2-camera, 2-frame session (the same render twice) with plates and the template beside it."""
    root = tmp_path / "session"
    cams = [v.camera for v in tiny_scene["views"]]
    write_session_manifest(root, SessionManifest(rig_name="tiny", fps=30.0, n_frames=2,
                                                 cameras=[{"name": c, "serial": ""} for c in cams]))
    for v, plate in zip(tiny_scene["views"], tiny_scene["plates"], strict=True):
        for f in range(2):
            write_png(root / "cams" / v.camera / f"{f:06d}.png", v.color)
        write_png(root / "background" / f"{v.camera}.png", plate)
    save_mesh(tmp_path / "template.ply", tiny_scene["doll"])
    return root


def test_segment_writes_masks_and_resumes(session, tiny_scene, tmp_path, capsys):
    out = tmp_path / "masks"
    rc = main(["-q", "object", "segment", str(session), "--template", str(tmp_path / "template.ply"),
               "--out", str(out), "--frames", "0:1"])
    assert rc == 0
    for v in tiny_scene["views"]:
        m = read_image(out / v.camera / "000000.png", unchanged=True)
        assert m.dtype == np.uint8 and set(np.unique(m)) <= {0, MASK_OCCLUDER, MASK_OBJECT}
        obj, occ = decode_mask(m)
        assert iou(obj, v.object_mask) > 0.85
        # the grey pixels are the skin seen in front (the finger), not the object: 0.79 of them on the true hand,
        # the rest its 1–2 px rim (the skin model's opening and the blend of skin and background)
        assert occ.sum() > 20 and v.hand_mask[occ].mean() > 0.7 and not (occ & obj).any()
        assert not (out / v.camera / "000001.png").exists()
    rep = json.loads((out / "segmentation.json").read_text())
    assert rep["views_written"] == 2 and rep["provenance"]["tool"] == "hmdo object segment"
    again = segment_session(session, out=out)  # all frames: frame 0 kept, frame 1 written
    assert again["views_kept"] == 2 and again["views_written"] == 2
    assert len(again["views"]) == 4


def test_missing_plate_is_one_clear_line(session, tmp_path, capsys):
    (session / "background" / "cam_01.png").unlink()
    rc = main(["object", "segment", str(session), "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("hmdo: error:") and "cam_01.png" in err[-1]


def test_plate_size_mismatch(session, tmp_path, capsys):
    write_png(session / "background" / "cam_00.png", np.zeros((10, 10, 3), np.uint8))
    rc = main(["object", "segment", str(session), "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 2 and "cam_00.png" in err and "size" in err


def test_net_method_needs_a_loadable_model(session, tmp_path, capsys):
    assert main(["object", "segment", str(session), "--method", "net", "--out", str(tmp_path / "m")]) == 2
    assert "--segment-model" in capsys.readouterr().err
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x00garbage")
    bad.with_name("bad.onnx.json").write_text('{"input_hw": [24, 32]}')
    assert main(["object", "segment", str(session), "--method", "net", "--segment-model", str(bad),
                 "--out", str(tmp_path / "m")]) == 2
    assert "bad.onnx" in capsys.readouterr().err.strip().splitlines()[-1]


def test_train_then_segment_with_net(session, tmp_path, capsys):
    pytest.importorskip("torch", reason="the learn extra (torch) is not installed")
    pytest.importorskip("onnx", reason="the learn extra (onnx) is not installed")
    model = tmp_path / "net.onnx"
    rc = main(["-q", "object", "train-segmenter", "--template", str(tmp_path / "template.ply"),
               "--backgrounds", str(session / "background"), "--out", str(model), "--train-steps", "2", "--batch", "2",
               "--size-px", "32", "--width", "4", "--hand-poses", "0", "--threads", "1"])
    assert rc == 0 and model.is_file()
    meta = json.loads(model.with_name("net.onnx.json").read_text())
    assert meta["input_hw"] == [24, 32] and meta["training"]["steps"] == 2
    out = tmp_path / "netmasks"
    assert main(["-q", "object", "segment", str(session), "--method", "net", "--segment-model", str(model),
                 "--out", str(out), "--frames", "1"]) == 0
    m = read_image(out / "cam_00" / "000001.png", unchanged=True)
    assert m.shape == (192, 256) and set(np.unique(m)) <= {0, 255}


def test_train_bad_template(tmp_path, capsys):
    bad = tmp_path / "t.ply"
    bad.write_text("ply\nnonsense\n")
    (tmp_path / "bg").mkdir()
    rc = main(["object", "train-segmenter", "--template", str(bad), "--backgrounds", str(tmp_path / "bg"),
               "--out", str(tmp_path / "n.onnx")])
    assert rc == 2 and "t.ply" in capsys.readouterr().err
    rc = main(["object", "train-segmenter", "--template", str(tmp_path / "nope.ply"), "--backgrounds",
               str(tmp_path / "bg"), "--out", str(tmp_path / "n.onnx")])
    assert rc == 2 and "nope.ply" in capsys.readouterr().err


def test_frame_indices():
    assert frame_indices(FrameRange(2, 5), 10) == [2, 3, 4] and frame_indices(FrameRange(8, None), 10) == [8, 9]
    assert frame_indices(None, 3) == [0, 1, 2] and frame_indices([4, 1], 5) == [4, 1]
    with pytest.raises(ValueError, match="--frames"):
        frame_indices(FrameRange(12, 14), 10)
    with pytest.raises(ValueError, match="out of range"):
        frame_indices([3, 10], 10)


def test_missing_template_is_one_clear_line(session, tmp_path, capsys):
    rc = main(["object", "segment", str(session), "--template", str(tmp_path / "absent.ply"),
               "--out", str(tmp_path / "m")])
    assert rc == 2 and "absent.ply" in capsys.readouterr().err.strip().splitlines()[-1]


def test_threads_do_not_change_the_masks_and_plates_from_a_captured_take(session, tmp_path):
    """Views segmented in threads equal one-at-a-time; an empty-studio take (cams/<cam>/<frame>.png, as
    `hmdo capture record` writes it) serves as the plates folder."""
    a = segment_session(session, out=tmp_path / "one", workers=1)
    take = tmp_path / "plates_take"
    for p in (session / "background").glob("*.png"):
        write_png(take / "cams" / p.stem / "000000.png", read_image(p))
    b = segment_session(session, out=tmp_path / "two", workers=2, background_dir=take)
    assert a["views_written"] == b["views_written"] == 4
    for key in a["views"]:
        cam, frame = key.split("/")
        ma = read_image(tmp_path / "one" / cam / f"{frame}.png", unchanged=True)
        mb = read_image(tmp_path / "two" / cam / f"{frame}.png", unchanged=True)
        assert np.array_equal(ma, mb), key
        assert a["views"][key]["area_px"] == b["views"][key]["area_px"]
