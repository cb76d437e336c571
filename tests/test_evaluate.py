"""``hmdo evaluate`` on hand-made cases with known answers: a perfect sequence, a shifted one, a partial one.

Truth: a 5 cm sphere dented by 3 mm at frame 1, translated along x frame by frame, a box finger touching
it, hand keypoints moving at constant velocity, two cameras whose true masks are rendered from the truth.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hmdo_geom.camera import Camera
from hmdo_geom.cli import main
from hmdo_geom.evaluate import evaluate_sequence, markdown_table, rotation_error_deg
from hmdo_geom.fileio import write_json, write_png
from hmdo_geom.mesh.io import save_mesh
from hmdo_geom.mesh.primitives import box, icosphere
from hmdo_geom.metrics import render_silhouette
from hmdo_geom.rig import Rig, save_rig
from hmdo_geom.transforms import look_at, rotvec_to_matrix

N = 3
RADIUS = 0.05
DENT = 0.003


def _pose(k):
    return rotvec_to_matrix(np.array([0.0, 0.0, 0.1 * k])), np.array([0.01 * k, 0.0, 0.06])


def _deformed(sphere, k):
    V = sphere.vertices.copy()
    if k == 1:
        sel = V[:, 0] > 0.045
        V[sel] *= (1 - DENT / RADIUS)
    return sphere.copy_with(vertices=V, vertex_normals=None)


def _finger(k):
    c = _pose(k)[1] + np.array([RADIUS + 0.014, 0.0, 0.0])
    return box((0.03, 0.012, 0.012), center=tuple(c))


def _keypoints(k):
    base = np.linspace([0.0, 0.0, 0.1], [0.1, 0.05, 0.2], 21)
    return base + 0.004 * k


def _track(path, shift=0.0):
    """hand/track.json whose joints and keypoints are the truth's moved by ``shift`` metres along x."""
    shift = np.array([shift, 0.0, 0.0])
    frames = [{"frame": k, "status": "tracked", "flags": [], "theta": None,
               "joints": (_keypoints(k)[:16] + shift).tolist(), "keypoints": (_keypoints(k) + shift).tolist()}
              for k in range(N)]
    write_json(path, {"schema_version": 1, "hands": [{"hand": "right", "frames": frames}]})


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval") / "session"
    sphere = icosphere(RADIUS, 3)
    K = np.array([[220.0, 0, 80], [0, 220, 60], [0, 0, 1]])
    cams = []
    for i, eye in enumerate([(0.45, 0.15, 0.3), (0.1, -0.5, 0.25)]):
        R, t = look_at(np.array(eye), np.array([0.01, 0.0, 0.06]))
        cams.append(Camera(name=f"cam_{i}", K=K, dist=np.zeros(5), size_wh=(160, 120), R=R, t=t))
    rig = Rig(name="tiny", cameras=tuple(cams))
    tr = root / "truth"
    save_rig(tr / "rig.json", rig)
    save_mesh(tr / "object.ply", sphere)
    write_json(tr / "object_poses.json", {"frame_of": "world_from_object", "frames": [
        {"frame": k, "R": _pose(k)[0], "t": _pose(k)[1]} for k in range(N)]})
    write_json(tr / "hand_poses.json", {"hands": [{"hand": "right", "frames": [
        {"frame": k, "joints": _keypoints(k)[:16], "keypoints": _keypoints(k)} for k in range(N)]}]})
    write_json(root / "manifest.json", {"fps": 100.0})
    for k in range(N):
        save_mesh(tr / "object" / f"{k:06d}.ply", _deformed(sphere, k))
        save_mesh(tr / "hand" / f"{k:06d}.ply", _finger(k))
        world = _deformed(sphere, k).transformed(*_pose(k))
        for c in cams:
            write_png(tr / "masks" / c.name / f"{k:06d}.png",
                      render_silhouette(world, c, occluder=_finger(k)).astype(np.uint8) * 255)
    return root, sphere


def _seq(root, sphere, *, shift=0.0, objects=True):
    """A reconstruction: the truth moved by ``shift`` metres along x (poses, meshes, hands, keypoints)."""
    d = np.array([shift, 0.0, 0.0])
    write_json(root / "poses.json", {"frame_of": "world_from_object", "units": "metres", "frames": [
        {"frame": k, "R": _pose(k)[0], "t": _pose(k)[1] + d} for k in range(N)]})
    for k in range(N):
        if objects:
            save_mesh(root / "object" / f"{k:06d}.ply", _deformed(sphere, k).transformed(_pose(k)[0],
                                                                                       _pose(k)[1] + d))
        save_mesh(root / "hand" / f"{k:06d}.ply", _finger(k).transformed(np.eye(3), d))
    _track(root / "hand" / "track.json", shift)


def test_rotation_error_deg():
    assert rotation_error_deg(np.eye(3), np.eye(3)) == pytest.approx(0.0, abs=1e-6)
    assert rotation_error_deg(rotvec_to_matrix(np.array([0, 0, np.radians(30)])), np.eye(3)) == pytest.approx(30)


def test_a_perfect_reconstruction_scores_zero_error(truth, tmp_path):
    session, sphere = truth
    _seq(tmp_path / "seq", sphere)
    s = evaluate_sequence(tmp_path / "seq", session)["summary"]
    for key in ("hand_joint_error_mm", "hand_keypoint_error_mm", "pose_rotation_error_deg",
                "pose_translation_error_mm", "vertex_error_mm", "contact_vertex_error_mm"):
        assert s[key] == pytest.approx(0.0, abs=1e-6), key
    # the same renderer made the true masks: identical silhouettes
    assert s["miou"] == pytest.approx(1.0) and set(s["miou_per_view"]) == {"cam_0", "cam_1"}
    # the rigid template misses the dent: its contact-region error is the dent depth (3 mm)
    assert s["rigid_contact_vertex_error_mm"] == pytest.approx(DENT * 1e3, rel=0.05)
    # the true shape at the (here exact) estimated pose is the truth; the one dented frame is no worse than rigid
    assert s["posed_truth_contact_vertex_error_mm"] == pytest.approx(0.0, abs=1e-6)
    assert s["contact_frames"] == 1 and s["contact_frames_worse_than_rigid"] == 0
    assert s["truth_invalid_frames"] is None  # no truth/contact.json
    # keypoints at constant velocity have no acceleration
    assert s["hand_jitter_mm_s2"] == pytest.approx(0.0, abs=1e-6)
    assert s["hand_jitter_truth_mm_s2"] == pytest.approx(0.0, abs=1e-6)
    assert s["contact_ratio"] == s["contact_ratio_truth"] >= 2 / 3  # the finger's corners touch in frames 0, 2
    assert s["intersection_cm3"] == s["intersection_truth_cm3"] > 0  # the finger is 1 mm inside the sphere
    assert s["penetration_mm"] == s["penetration_truth_mm"] > 0


def test_a_shifted_reconstruction_scores_the_shift(truth, tmp_path):
    session, sphere = truth
    _seq(tmp_path / "seq", sphere, shift=0.002)
    res = evaluate_sequence(tmp_path / "seq", session)
    s = res["summary"]
    for key in ("hand_joint_error_mm", "hand_keypoint_error_mm", "pose_translation_error_mm", "vertex_error_mm"):
        assert s[key] == pytest.approx(2.0, abs=1e-6), key
    assert s["pose_rotation_error_deg"] == pytest.approx(0.0, abs=1e-6)
    assert 0.5 < s["miou"] < 1.0  # a 2 mm shift is a few pixels at this scale
    # the pose bound is the pose's own error: the true shape placed 2 mm off
    assert s["posed_truth_contact_vertex_error_mm"] == pytest.approx(2.0, abs=1e-6)
    assert [r["frame"] for r in res["frames"]] == list(range(N))


def test_a_deformation_that_overshoots_counts_as_worse_than_rigid(truth, tmp_path):
    session, sphere = truth
    seq = tmp_path / "seq"
    _seq(seq, sphere)
    over = sphere.vertices.copy()
    sel = over[:, 0] > 0.045
    over[sel] *= 1 - 3 * DENT / RADIUS  # a 9 mm dent where the truth has 3 mm: 6 mm off, rigid 3 mm off
    save_mesh(seq / "object" / f"{1:06d}.ply",
              sphere.copy_with(vertices=over, vertex_normals=None).transformed(*_pose(1)))
    write_json(session / "truth" / "contact.json", {"frames": [{"frame": k, "valid": k != 2} for k in range(N)]})
    try:
        s = evaluate_sequence(seq, session)["summary"]
    finally:
        (session / "truth" / "contact.json").unlink()
    assert s["contact_vertex_error_mm"] == pytest.approx(2 * s["rigid_contact_vertex_error_mm"], rel=0.05)
    assert s["contact_frames_worse_than_rigid"] == 1
    assert s["truth_invalid_frames"] == 1


def test_a_partial_sequence_gives_the_metrics_it_can(truth, tmp_path, capsys):
    session, _ = truth
    (tmp_path / "seq" / "hand").mkdir(parents=True)
    _track(tmp_path / "seq" / "hand" / "track.json", 0.001)
    js = tmp_path / "out.json"
    assert main(["evaluate", str(tmp_path / "seq"), "--truth", str(session), "--json", str(js)]) == 0
    table = capsys.readouterr().out
    s = json.loads(js.read_text())["summary"]
    assert s["hand_joint_error_mm"] == pytest.approx(1.0, abs=1e-6)
    assert s["pose_rotation_error_deg"] is None and s["vertex_error_mm"] is None and s["miou"] is None
    assert "| object rotation error | – | deg |" in table
    assert markdown_table(json.loads(js.read_text())).startswith("Evaluation of")


def test_evaluate_bad_inputs(truth, tmp_path, capsys):
    session, _ = truth
    assert main(["evaluate", str(tmp_path / "nope"), "--truth", str(session)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    (tmp_path / "empty").mkdir()
    assert main(["evaluate", str(tmp_path / "empty"), "--truth", str(session)]) == 2
    assert "no frame" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "empty"), "--truth", str(tmp_path)]) == 2
    assert "truth" in capsys.readouterr().err


def test_a_template_with_other_vertices_is_read_through_the_true_surface(truth, tmp_path):
    """A template built from a scan has its own vertices: the truth is read at their closest true points."""
    from hmdo_geom.mesh.closest import closest_surface_points

    session, sphere = truth
    template = icosphere(RADIUS, 2)  # 162 vertices, not the truth's 642
    save_mesh(tmp_path / "tpl" / "template.ply", template)
    corr = closest_surface_points(sphere, template.vertices)
    for shift in (0.0, 0.002):
        seq = tmp_path / f"seq_{shift}"
        _seq(seq, sphere, objects=False)
        write_json(seq / "manifest.json", {"provenance": {"config": {"template_dir": str(tmp_path / "tpl")}}})
        for k in range(N):  # the truth's deformed surface at the template's vertices, moved by `shift`
            on_truth = corr.interpolate(_deformed(sphere, k).transformed(*_pose(k)))
            save_mesh(seq / "object" / f"{k:06d}.ply", template.copy_with(vertices=on_truth + [shift, 0, 0],
                                                                          vertex_normals=None))
        res = evaluate_sequence(seq, session)
        s = res["summary"]
        assert s["vertex_error_mm"] == pytest.approx(shift * 1e3, abs=1e-6)
        assert s["contact_vertex_error_mm"] == pytest.approx(shift * 1e3, abs=1e-6)
        # the coarse sphere's vertices lie on the fine one's circumsphere: within the chord sag (< 0.2 mm)
        assert 0 <= s["truth_correspondence"]["max_mm"] < 0.2
        assert "closest point on the true rest shape" in markdown_table(res)
