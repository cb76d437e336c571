"""``hmdo reconstruct`` on a session whose cameras missed frames (manifest ``missing_frames``, as
``hmdo capture import`` writes it for a dropped frame).

The session: 4 cameras at 1/8 of the paper's resolution (256×192), 3 frames of a squeeze of the tiger doll, its
**simulated**-detector keypoints (``kp2d.json``, which has detections in every view: the pipeline must drop those
of views the session did not record) and, standing in for the segmenter, the **truth** masks (``truth/masks``,
given as ``--masks``: at this resolution the classical segmenter keeps the arm and the pose search fails with
or without missing views; the masks stage's handling of missing views is tested on its own below). Copies of it
lose image files and list them under ``missing_frames``:

* ``cam_gone``: one camera misses every frame; it must reconstruct exactly as the same session with that camera
  removed from the manifest, the folder and the rig (the view absent by construction);
* ``gappy``: one camera misses frame 1 and no camera recorded frame 2: the run finishes, frame 2 is skipped and
  named in every stage's record, frame 0 is the complete session's, frame 1 lacks that view in every stage.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from hmdo_geom.fileio import read_json, write_json

N_FRAMES = 3
GONE = "cam_01"  #: the camera that misses frames


@pytest.fixture(scope="module")
def case(tmp_path_factory, pipeline_case):
    c = pipeline_case(tmp_path_factory.mktemp("missing"), n_frames=N_FRAMES)
    assert GONE in read_json(c["session"] / "manifest.json")["cameras"][1]["name"]
    return c


def _options(case, **over):
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions

    kw = {"keypoints": case["keypoints"], "hand_model": case["hand_model"],
          "masks": case["session"] / "truth" / "masks",  # truth masks: a stand-in for the segmenter
          "pose": PoseSearchOptions(population=120, iterations=10, tracking_population=60),
          "deform": SequenceDeformOptions(deform=DeformOptions(max_iterations=2), metrics=False),
          "overlay_frames": 3}
    kw.update(over)
    return ReconstructOptions(**kw)


def _drop_frames(src, dst, missing: dict[str, list[int]]):
    """A copy of session ``src`` whose cameras lack the frames of ``missing`` (files deleted, manifest lists them)."""
    shutil.copytree(src, dst)
    for cam, ks in missing.items():
        for k in ks:
            (dst / "cams" / cam / f"{k:06d}.png").unlink()
    man = read_json(dst / "manifest.json")
    man["missing_frames"] = missing
    write_json(dst / "manifest.json", man)
    return dst


def _without_camera(src, dst, rig_src, cam: str):
    """A copy of session ``src``, its rig and its keypoints without camera ``cam`` at all: (session, rig path)."""
    from hmdo_geom.hand.kp2d import read_kp2d, write_kp2d

    shutil.copytree(src, dst)
    kp = read_kp2d(src / "kp2d.json")
    write_kp2d(dst / "kp2d.json", kp.for_cameras([c for c in kp.cameras if c != cam]))
    shutil.rmtree(dst / "cams" / cam)
    man = read_json(dst / "manifest.json")
    man["cameras"] = [c for c in man["cameras"] if c["name"] != cam]
    write_json(dst / "manifest.json", man)
    rig = read_json(rig_src)
    rig["cameras"] = [c for c in rig["cameras"] if c["name"] != cam]
    write_json(dst.parent / f"rig_without_{cam}.json", rig)
    return dst, dst.parent / f"rig_without_{cam}.json"


def _run(case, session, out, rig=None, **over):
    from hmdo_geom.pipeline import reconstruct

    return reconstruct(session, rig or case["rig"], case["template"], out, _options(case, **over))


def _hand(out, k):
    """(N, 3) vertices of every hand mesh of frame ``k`` (``hand/<k>.ply`` or ``hand/<k>_<side>.ply``)."""
    from hmdo_geom.dataset import hand_mesh_paths
    from hmdo_geom.mesh.io import load_mesh

    paths = hand_mesh_paths(out / "hand", k)
    assert paths, f"no hand mesh of frame {k} in {out}"
    return np.concatenate([load_mesh(p).vertices for p in paths])


def _object(out, k):
    from hmdo_geom.mesh.io import load_mesh

    return load_mesh(out / "object" / f"{k:06d}.ply").vertices


def _poses(out):
    from hmdo_geom.dataset import read_object_poses

    return read_object_poses(out / "poses.json")


@pytest.fixture(scope="module")
def full_run(case):
    out = case["root"] / "seq_full"
    return out, _run(case, case["session"], out)


def test_a_camera_missing_every_frame_is_the_session_without_it(case, caplog):
    session = _drop_frames(case["session"], case["root"] / "session_cam_gone", {GONE: list(range(N_FRAMES))})
    ref_session, ref_rig = _without_camera(case["session"], case["root"] / "session_3cams", case["rig"], GONE)
    out, ref = case["root"] / "seq_cam_gone", case["root"] / "seq_3cams"
    with caplog.at_level("INFO"):
        res = _run(case, session, out)
    _run(case, ref_session, ref, rig=ref_rig, keypoints=ref_session / "kp2d.json")
    assert res.frames == list(range(N_FRAMES))
    # logged once per stage, with counts, not once per image
    absent = [r.getMessage() for r in caplog.records if "absent" in r.getMessage() and "not recorded" in r.getMessage()]
    assert len(absent) == 5 and all(f"{GONE} {N_FRAMES}" in m for m in absent), absent
    assert any("hand detection(s) in views the session did not record" in r.getMessage() for r in caplog.records)
    for k in range(N_FRAMES):
        assert not (out / "overlays" / "pose" / GONE / f"{k:06d}.png").exists()
        assert (out / "overlays" / "pose" / "cam_00" / f"{k:06d}.png").is_file()
    # The same result but for the hand triangulation's RANSAC, whose round-robin schedule of view pairs depends
    # on the number of views (4 with one empty, or 3): where it tries the pairs in another order it may keep
    # other inliers. Measured: frames 0-1 identical, frame 2 hand 2.4 mm max / 0.9 mm mean apart, pose 0.3 mm
    # and 0.15°, object 0.5 mm. Bounds: well inside the tracked hand's own error against the truth (2-5 mm) and
    # the pose search's tracking precision (a few mm, ~1°).
    pa, pb = _poses(out), _poses(ref)
    assert sorted(pa) == sorted(pb) == list(range(N_FRAMES))
    for k in range(N_FRAMES):
        dh = np.linalg.norm(_hand(out, k) - _hand(ref, k), axis=1)
        assert dh.max() < 5e-3 and dh.mean() < 1.5e-3, (k, dh.max(), dh.mean())
        assert np.linalg.norm(pa[k][1] - pb[k][1]) < 2e-3 and _angle_deg(pa[k][0], pb[k][0]) < 1.0, k
        assert np.linalg.norm(_object(out, k) - _object(ref, k), axis=1).max() < 5e-3, k
    # the first frame's keypoints are the same in both runs: its hand is exactly the 3-camera session's
    np.testing.assert_allclose(_hand(out, 0), _hand(ref, 0), atol=1e-9)
    kp = read_json(out / "kp2d.json") if (out / "kp2d.json").exists() else None
    assert kp is None  # the given keypoint file is used as is (its absent views cleared in memory)
    rec = read_json(out / "poses.json")["frames"][0]
    assert rec["absent_views"] == [GONE] and rec["ious"][GONE] is None
    stages = read_json(out / "reports" / "pipeline.json")["runs"][-1]["stages"]
    assert all(stages[s]["missing_views"] == N_FRAMES and stages[s]["skipped_frames"] == [] for s in stages)


def test_gaps_and_a_frame_no_camera_recorded(case, full_run):
    from hmdo_geom.pipeline import without_absent_views

    cams = [c["name"] for c in read_json(case["session"] / "manifest.json")["cameras"]]
    missing = {GONE: [1, 2], **{c: [2] for c in cams if c != GONE}}
    session = _drop_frames(case["session"], case["root"] / "session_gappy", missing)
    out = case["root"] / "seq_gappy"
    res = _run(case, session, out)
    full, full_res = full_run
    assert res.frames == [0, 1]
    stages = read_json(out / "reports" / "pipeline.json")["runs"][-1]["stages"]
    for s in ("keypoints", "hand", "masks", "object_pose", "deform"):
        assert stages[s]["skipped_frames"] == [2] and stages[s]["missing_views"] == 1, s
    assert not list((out / "hand").glob("000002*")) and not (out / "object" / "000002.ply").exists()
    assert sorted(_poses(out)) == [0, 1]
    # frame 0 was recorded by every camera: the complete session's result, stage by stage
    np.testing.assert_allclose(_hand(out, 0), _hand(full, 0), atol=1e-9)
    np.testing.assert_allclose(_poses(out)[0][1], _poses(full)[0][1], atol=1e-9)
    np.testing.assert_allclose(_object(out, 0), _object(full, 0), atol=1e-9)
    rec = {r["frame"]: r for r in read_json(out / "poses.json")["frames"]}
    assert "absent_views" not in rec[0] and rec[1]["absent_views"] == [GONE] and rec[1]["ious"][GONE] is None
    # the keypoints the pipeline tracks from: the view cleared, every other view untouched
    from hmdo_geom.hand.kp2d import read_kp2d

    kp = read_kp2d(case["keypoints"], camera_names=cams)
    cleared, n = without_absent_views(kp, {1: [GONE]})
    j = cams.index(GONE)
    assert n >= 1 and np.isnan(cleared.points[1, j]).all() and not cleared.confidence[1, j].any()
    np.testing.assert_array_equal(np.delete(cleared.points, j, axis=1), np.delete(kp.points, j, axis=1))
    # frame 1 is fitted without that view: the hand tracker saw the hand in one view fewer (3 of 4 views saw it:
    # the hand's fit with 2 differs from the complete session's by centimetres at the fingers, which is what
    # dropping a view does, not a fault of the plumbing; test_a_camera_missing_every_frame_is_... checks the
    # equivalence), and the object pose from 3 masks of 4 stays within 5 mm and 3° of the complete session's
    # (measured 1.2 mm, 1.6°)
    seen = {(r["frame"], r["hand"]): r["n_views_seeing"] for r in read_json(out / "reports" / "hand.json")["frames"]}
    seen_full = {(r["frame"], r["hand"]): r["n_views_seeing"]
                 for r in read_json(full / "reports" / "hand.json")["frames"]}
    assert seen[0, "right"] == seen_full[0, "right"] and seen[1, "right"] == seen_full[1, "right"] - 1
    Ra, ta = _poses(out)[1]
    Rb, tb = _poses(full)[1]
    assert np.linalg.norm(ta - tb) < 5e-3 and _angle_deg(Ra, Rb) < 3.0


def _angle_deg(Ra, Rb) -> float:
    """Angle between two rotations, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def test_segmentation_writes_no_mask_for_an_unrecorded_view(case, tmp_path):
    from hmdo_geom.segment.session import segment_session

    session = _drop_frames(case["session"], tmp_path / "s", {GONE: [1]})
    rep = segment_session(session, out=tmp_path / "masks", frames=[0, 1], template=case["template"])
    ref = segment_session(case["session"], out=tmp_path / "masks_ref", frames=[0, 1], template=case["template"])
    assert rep["missing_views"] == [f"{GONE}/000001"] and ref["missing_views"] == []
    assert rep["views_written"] == ref["views_written"] - 1 == 7
    assert not (tmp_path / "masks" / GONE / "000001.png").exists()
    for cam in read_json(session / "manifest.json")["cameras"]:
        for k in (0, 1):
            if (cam["name"], k) != (GONE, 1):
                np.testing.assert_array_equal(_read(tmp_path / "masks", cam["name"], k),
                                              _read(tmp_path / "masks_ref", cam["name"], k))


def _read(masks, cam, k):
    from hmdo_geom.segment.session import read_masks

    return read_masks(masks, cam, k)


def test_no_recorded_frame_in_the_selection_is_a_clear_error(case):
    from hmdo_geom.pipeline import check_inputs

    cams = [c["name"] for c in read_json(case["session"] / "manifest.json")["cameras"]]
    session = _drop_frames(case["session"], case["root"] / "session_none", {c: [1] for c in cams})
    with pytest.raises(ValueError, match="no camera recorded"):
        check_inputs(session, case["rig"], case["template"], _options(case, frames=(1, 2)))
    inp = check_inputs(session, case["rig"], case["template"], _options(case))
    assert inp.frames == (0, 2) and inp.skipped == (1,) and inp.missing == {}


def test_detect_images_leaves_unrecorded_views_empty(case, tmp_path):
    """The keypoint detector (here a stand-in backend that finds one fixed right hand in every image it is given)
    is never handed an unrecorded view; that view reads NaN / confidence 0."""
    from hmdo_geom.dataset import read_session
    from hmdo_geom.hand.detect.base import HandDetection, KeypointBackend, detect_images

    session = read_session(_drop_frames(case["session"], tmp_path / "s", {GONE: [1]}))

    class Fixed(KeypointBackend):
        name = "fixed-stand-in"

        def __init__(self):
            self.seen = 0

        def detect(self, image):
            self.seen += 1
            return [HandDetection(hand="right", points=np.full((21, 2), 5.0), confidence=np.ones(21), score=1.0)]

    be = Fixed()
    kp = detect_images(be, session)
    assert be.seen == 4 * N_FRAMES - 1
    j = list(kp.cameras).index(GONE)
    assert np.isnan(kp.points[1, j]).all() and not kp.confidence[1, j].any()
    assert kp.confidence[0, j].all() and kp.confidence[1, (j + 1) % 4].all()
