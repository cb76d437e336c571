"""The sequence archive (hmdo_geom.archive): round trip of a sequence folder written here, PLY export, bad files."""

import json
import shutil

import numpy as np
import pytest

from hmdo_geom.archive import export_obj_sequence, export_ply_sequence, read_archive, unpack_masks, write_archive
from hmdo_geom.dataset import SequenceLayout
from hmdo_geom.fileio import write_json, write_png
from hmdo_geom.mesh.io import load_mesh, save_mesh
from hmdo_geom.mesh.primitives import icosphere
from hmdo_geom.transforms import rotvec_to_matrix

FRAMES = (0, 1, 2)
CAMS = ("cam_00", "cam_01")


def _pose(k):
    return rotvec_to_matrix(np.array([0.0, 0.0, 0.3 * k])), np.array([0.01 * k, -0.02, 0.05 + 0.001 * k])


def _write_case(root):
    """SEQ (object, one unnamed hand mesh + its track.json side, poses, contact) and a 2-camera session."""
    seq = root / "seq"
    lay = SequenceLayout(seq)
    obj = icosphere(0.05, 2)
    hand = icosphere(0.02, 1)
    rng = np.random.default_rng(0)
    truth = {"obj": {}, "hand": {}, "disp": {}, "masks": {}}
    track = []
    for k in FRAMES:
        R, t = _pose(k)
        o = obj.transformed(R, t)
        o = o.copy_with(vertices=o.vertices + rng.normal(0, 1e-3, o.vertices.shape))
        h = hand.transformed(np.eye(3), np.array([0.06, 0.0, 0.05 + 0.002 * k]))
        save_mesh(lay.object(k), o)
        save_mesh(lay.hand(k), h)
        d = rng.normal(0, 2.0, (len(obj.vertices), 3))
        d[: len(d) // 2] = 0.0
        lay.contact(k).parent.mkdir(parents=True, exist_ok=True)
        np.savez(lay.contact(k), displacement_mm=d, magnitude_mm=np.linalg.norm(d, axis=1))
        truth["obj"][k], truth["hand"][k], truth["disp"][k] = o.vertices, h.vertices, d
        track.append({"frame": k, "status": "ok", "flags": [], "theta": [0.1 * k] * 28,
                      "joints": (np.arange(48).reshape(16, 3) * 1e-3 + k).tolist(),
                      "keypoints": (np.arange(63).reshape(21, 3) * 1e-3 - k).tolist()})
        for c in CAMS:
            m = (rng.random((12, 16)) > 0.5).astype(np.uint8) * 255
            write_png(seq / "masks" / c / f"{k:06d}.png", m)
            truth["masks"][(k, c)] = m > 127
            write_png(root / "session" / "cams" / c / f"{k:06d}.png", np.zeros((12, 16, 3), np.uint8))
    write_json(lay.poses, {"frame_of": "world_from_object", "units": "metres",
                           "frames": [{"frame": k, "R": _pose(k)[0], "t": _pose(k)[1]} for k in FRAMES]})
    write_json(seq / "hand" / "track.json", {"schema_version": 1, "hands": [{"hand": "right", "frames": track}]})
    return seq, root / "session", obj, hand, truth


@pytest.fixture
def case(tmp_path):
    return _write_case(tmp_path)


def test_round_trip(case, tmp_path):
    seq, session, obj, hand, truth = case
    save_mesh(tmp_path / "template" / "template.ply", obj)
    meta = write_archive(seq, tmp_path / "a.npz", session=session, template=tmp_path / "template", pack_masks=True)
    arc = read_archive(tmp_path / "a.npz")
    assert arc["metadata"] == json.loads(json.dumps(meta)) and meta["hands"] == ["right"]
    assert meta["units"]["vertices"] == "metres" and meta["mesh_frame"] == "world"
    np.testing.assert_array_equal(arc["frames"], FRAMES)
    np.testing.assert_array_equal(arc["object_faces"], obj.faces)
    np.testing.assert_array_equal(arc["hand_right_faces"], hand.faces)
    assert arc["object_vertices"].shape == (3, len(obj.vertices), 3)
    for i, k in enumerate(FRAMES):
        # float32 storage: ~1e-8 m at these coordinates
        np.testing.assert_allclose(arc["object_vertices"][i], truth["obj"][k], atol=1e-7)
        np.testing.assert_allclose(arc["hand_right_vertices"][i], truth["hand"][k], atol=1e-7)
        np.testing.assert_allclose(arc["displacement_mm"][i], truth["disp"][k], atol=1e-5)
        np.testing.assert_allclose(arc["contact_mm"][i], np.linalg.norm(truth["disp"][k], axis=1), atol=1e-5)
        R, t = _pose(k)
        np.testing.assert_allclose(arc["world_from_object"][i][:3, :3], R, atol=1e-12)
        np.testing.assert_allclose(arc["world_from_object"][i][:3, 3], t, atol=1e-12)
        np.testing.assert_array_equal(arc["world_from_object"][i][3], [0, 0, 0, 1])
        # the rest shape posed by the archived pose is the object up to the noise added (σ 1 mm)
        posed = arc["template_vertices"] @ arc["world_from_object"][i][:3, :3].T + arc["world_from_object"][i][:3, 3]
        assert np.abs(posed - arc["object_vertices"][i]).max() < 6e-3
        np.testing.assert_allclose(arc["hand_right_theta"][i], 0.1 * k)
        assert arc["hand_right_joints"].shape == (3, 16, 3) and arc["hand_right_keypoints"].shape == (3, 21, 3)
        np.testing.assert_allclose(arc["hand_right_keypoints"][i, 0], [-k, 1e-3 - k, 2e-3 - k])
    assert arc["hand_right_status"].tolist() == ["ok"] * 3
    assert list(arc["cameras"]) == list(CAMS)
    for ci, c in enumerate(CAMS):
        for i, k in enumerate(FRAMES):
            assert (session / arc["image_paths"][ci, i]).is_file()
            assert (seq / arc["mask_paths"][ci, i]).samefile(seq / "masks" / c / f"{k:06d}.png")
    masks = unpack_masks(arc)
    assert masks.shape == (3, 2, 12, 16)
    for ci, c in enumerate(CAMS):
        for i, k in enumerate(FRAMES):
            np.testing.assert_array_equal(masks[i, ci], truth["masks"][(k, c)])


def test_missing_frames_are_nan(case, tmp_path):
    seq, _, obj, _, _ = case
    (seq / "object" / "000001.ply").unlink()
    (seq / "contact" / "000002.npz").unlink()
    write_archive(seq, tmp_path / "a.npz")
    arc = read_archive(tmp_path / "a.npz")
    assert np.isnan(arc["object_vertices"][1]).all() and np.isfinite(arc["object_vertices"][[0, 2]]).all()
    assert np.isnan(arc["contact_mm"][2]).all() and np.isfinite(arc["contact_mm"][:2]).all()
    assert "image_paths" not in arc and "masks_packed" not in arc


def test_ply_export_merges_hand_and_object_with_contact_colours(case, tmp_path):
    seq, _, obj, hand, truth = case
    write_archive(seq, tmp_path / "a.npz")
    files = export_ply_sequence(tmp_path / "a.npz", tmp_path / "ply", max_mm=5.0)
    assert [f.name for f in files] == [f"{k:06d}.ply" for k in FRAMES]
    m = load_mesh(files[1])
    n = len(obj.vertices)
    assert len(m.vertices) == n + len(hand.vertices) and len(m.faces) == len(obj.faces) + len(hand.faces)
    np.testing.assert_allclose(m.vertices[:n], truth["obj"][1], atol=1e-6)
    np.testing.assert_allclose(m.vertices[n:], truth["hand"][1], atol=1e-6)
    np.testing.assert_array_equal(m.faces[len(obj.faces):], hand.faces + n)
    mag = np.linalg.norm(truth["disp"][1], axis=1)
    zero, high = m.vertex_colors[:n][mag == 0], m.vertex_colors[:n][mag >= 5.0]
    assert len(np.unique(zero, axis=0)) == 1 and len(np.unique(high, axis=0)) == 1  # the colormap's two ends
    assert not np.array_equal(zero[0], high[0])
    assert (m.vertex_colors[n:] == m.vertex_colors[n]).all()
    # straight from the folder gives the same meshes
    again = export_ply_sequence(seq, tmp_path / "ply2", max_mm=5.0)
    np.testing.assert_array_equal(load_mesh(again[1]).vertex_colors, m.vertex_colors)
    assert sorted(p.name for p in (tmp_path / "ply2").iterdir()) == ["000000.ply", "000001.ply", "000002.ply",
                                                                     "export.json"]
    # OBJ: the same vertices, faces and colours
    obj_files = export_obj_sequence(tmp_path / "a.npz", tmp_path / "obj", max_mm=5.0)
    mo = load_mesh(obj_files[1])
    np.testing.assert_allclose(mo.vertices, m.vertices, atol=1e-6)
    np.testing.assert_array_equal(mo.faces, m.faces)
    np.testing.assert_array_equal(mo.vertex_colors, m.vertex_colors)


def test_cli_export(case, tmp_path, monkeypatch):
    import hmdo_geom.cli as cli

    if "hmdo_geom.archive_cli" not in cli.COMMAND_GROUPS:
        monkeypatch.setattr(cli, "COMMAND_GROUPS", cli.COMMAND_GROUPS + ("hmdo_geom.archive_cli",))
    seq = case[0]
    assert cli.main(["-q", "export", str(seq), "--archive", str(tmp_path / "a.npz"), "--ply", str(tmp_path / "p")]) == 0
    assert cli.main(["-q", "export", str(seq), "--obj", str(tmp_path / "o")]) == 0
    assert len(list((tmp_path / "o").glob("*.obj"))) == 3
    assert read_archive(tmp_path / "a.npz")["frames"].tolist() == list(FRAMES)
    assert len(list((tmp_path / "p").glob("*.ply"))) == 3
    assert cli.main(["export", str(seq)]) == 2
    assert cli.main(["export", str(seq), "--archive", str(tmp_path / "a.zip")]) == 2


def test_bad_files(case, tmp_path):
    seq = case[0]
    with pytest.raises(FileNotFoundError, match="no such archive"):
        read_archive(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match=r"junk.npz: not an NPZ archive"):
        read_archive(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match=r"other.npz: missing key 'metadata'"):
        read_archive(tmp_path / "other.npz")
    np.savez(tmp_path / "schema.npz", metadata=np.asarray(json.dumps({"schema": "x"})), frames=np.arange(2))
    with pytest.raises(ValueError, match=r"metadata.schema: expected 'hmdo-sequence-archive', got 'x'"):
        read_archive(tmp_path / "schema.npz")
    write_archive(seq, tmp_path / "a.npz")
    arc = dict(np.load(tmp_path / "a.npz"))
    np.savez(tmp_path / "short.npz", **{**arc, "object_vertices": arc["object_vertices"][:2]})
    with pytest.raises(ValueError, match=r"short.npz: object_vertices: expected 3 frames along axis 0"):
        read_archive(tmp_path / "short.npz")
    np.savez(tmp_path / "faces.npz", **{**arc, "object_faces": arc["object_faces"] + 10**6})
    with pytest.raises(ValueError, match=r"faces.npz: object_faces: indices must lie in"):
        read_archive(tmp_path / "faces.npz")
    np.savez(tmp_path / "order.npz", **{**arc, "frames": arc["frames"][::-1].copy()})
    with pytest.raises(ValueError, match=r"order.npz: frames: expected ascending integers"):
        read_archive(tmp_path / "order.npz")
    shutil.rmtree(seq / "masks")
    with pytest.raises(ValueError, match="pack_masks: no masks folder"):
        write_archive(seq, tmp_path / "d.npz", pack_masks=True)
    with pytest.raises(FileNotFoundError, match="no such masks folder"):
        write_archive(seq, tmp_path / "d.npz", masks=tmp_path / "nomasks")
    save_mesh(tmp_path / "t2.ply", icosphere(0.05, 1))
    with pytest.raises(ValueError, match=r"t2.ply: faces differ from the sequence's objects"):
        write_archive(seq, tmp_path / "e.npz", template=tmp_path / "t2.ply")
    # a frame whose object has another topology
    save_mesh(SequenceLayout(seq).object(2), icosphere(0.05, 1))
    with pytest.raises(ValueError, match=r"object/000002.ply: topology differs"):
        write_archive(seq, tmp_path / "b.npz")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no frames to archive"):
        write_archive(tmp_path / "empty", tmp_path / "c.npz")
