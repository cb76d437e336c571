"""The reconstructed-sequence reader (hmdo_geom.dataset.Sequence) on a sequence folder written here."""

import numpy as np
import pytest

from hmdo_geom.dataset import SequenceLayout, read_sequence
from hmdo_geom.fileio import write_json
from hmdo_geom.mesh.io import save_mesh
from hmdo_geom.mesh.primitives import icosphere


def _write_seq(root):
    lay = SequenceLayout(root)
    obj = icosphere(0.05, 2)
    hand = icosphere(0.02, 1)
    R = np.eye(3)
    for k in (0, 1, 2):
        t = np.array([0.0, 0.0, 0.01 * k])
        save_mesh(lay.object(k), obj.transformed(R, t))
        save_mesh(lay.hand(k), hand)
        lay.contact(k).parent.mkdir(parents=True, exist_ok=True)
        np.savez(lay.contact(k), displacement_mm=np.full((len(obj.vertices), 3), float(k)))
    save_mesh(lay.hand(1, "left"), hand)
    write_json(lay.poses, {"frame_of": "world_from_object", "units": "metres",
                           "frames": [{"frame": k, "R": R, "t": [0.0, 0.0, 0.01 * k]} for k in (0, 1, 2)]})
    write_json(root / "hand" / "track.json", {"schema_version": 1, "hands": [
        {"hand": "right", "frames": [{"frame": 1, "flags": [], "theta": [0.0] * 3}]}]})
    return obj


def test_sequence_reads_every_part(tmp_path):
    obj = _write_seq(tmp_path / "seq")
    seq = read_sequence(tmp_path / "seq")
    assert seq.frames == [0, 1, 2] and len(seq) == 3
    fr = seq[1]
    assert set(fr.hands) == {"", "left"}
    assert fr.object.vertices.shape == obj.vertices.shape
    np.testing.assert_allclose(fr.world_from_object[1], [0.0, 0.0, 0.01])
    np.testing.assert_allclose(fr.object.vertices - obj.vertices, np.tile([0.0, 0.0, 0.01], (len(obj.vertices), 1)),
                               atol=1e-7)
    assert fr.displacement_mm.shape == (len(obj.vertices), 3) and fr.displacement_mm[0, 0] == 1.0
    assert fr.hand_state["right"]["theta"] == [0.0] * 3 and seq[0].hand_state == {}
    assert [f.frame for f in seq] == [0, 1, 2]
    with pytest.raises(KeyError, match="no frame 7"):
        seq[7]


def test_sequence_rejects_bad_poses(tmp_path):
    root = tmp_path / "seq"
    root.mkdir()
    write_json(root / "poses.json", {"frames": [{"frame": "zero"}]})
    with pytest.raises(ValueError, match=r"poses.json: frames\[0\].frame"):
        read_sequence(root)
    with pytest.raises(FileNotFoundError, match="no such sequence folder"):
        read_sequence(tmp_path / "missing")


def test_poses_round_trip_and_one_line_errors(tmp_path):
    from scipy.spatial.transform import Rotation

    from hmdo_geom.dataset import read_object_poses, read_poses_document, write_poses

    layout = SequenceLayout(tmp_path)
    R = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    recs = [{"frame": 3, "R": R.tolist(), "t": [0.01, 0.02, 0.3], "miou": 0.9},
            {"frame": 1, "R": None, "t": None, "failed": True}]
    write_poses(layout.poses, recs, {"population": 8})
    doc = read_poses_document(tmp_path)  # the SEQ folder or the file
    assert [r["frame"] for r in doc["frames"]] == [1, 3] and doc["config"] == {"population": 8}
    poses = read_object_poses(layout.poses)
    assert list(poses) == [3]  # the failed frame has no pose
    np.testing.assert_array_equal(poses[3][0], R)
    np.testing.assert_array_equal(poses[3][1], [0.01, 0.02, 0.3])
    write_json(layout.poses, {"frame_of": "world_from_object", "frames": [{"frame": 0, "R": np.eye(3).tolist(),
                                                                           "t": [0, 0]}]})
    with pytest.raises(ValueError, match=r"poses.json: frames\[0\]: R \(3, 3\) / t \(2,\)"):
        read_object_poses(tmp_path)
    write_json(layout.poses, {"frame_of": "cam_from_world", "frames": []})
    with pytest.raises(ValueError, match="frame_of"):
        read_poses_document(tmp_path)
    with pytest.raises(FileNotFoundError, match="no object poses"):
        read_poses_document(tmp_path / "missing")
