"""``hmdo reconstruct`` end to end on a tiny synthetic session: layout, resume equality, evaluation, bad inputs.

The session: 4 cameras at 1/8 of the paper's resolution (256×192), 3 frames of a squeeze of the tiger doll,
its simulated-detector keypoints (``kp2d.json``) and ground truth. The pose search and the deformation run
with reduced budgets (the tests check the plumbing and resume, the stage tests check the stages).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hmdo_geom.cli import main

N_FRAMES = 3
@pytest.fixture(scope="module")
def case(tmp_path_factory, pipeline_case):
    """session/ (with truth/), template/ (template.ply + graph.npz) and hand.npz (the open hand model)."""
    # the oracle detector: these tests check the pipeline's mechanics and a < 10 mm hand bound at 256×192 over
    # 4 views, which the honest model (MediaPipe's misses, swaps, bias) is not meant to meet (benchmarks/hand_views.py
    # measures it)
    return pipeline_case(tmp_path_factory.mktemp("pipeline"), n_frames=N_FRAMES, oracle=True)


def _options(case, **over):
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions

    kw = {"keypoints": case["keypoints"], "hand_model": case["hand_model"], "segment": "classical",
          "pose": PoseSearchOptions(population=60, iterations=5, tracking_population=40),
          "deform": SequenceDeformOptions(deform=DeformOptions(max_iterations=2), metrics=False),
          "overlay_frames": 1}
    kw.update(over)
    return ReconstructOptions(**kw)


@pytest.fixture(scope="module")
def full_run(case):
    from hmdo_geom.pipeline import reconstruct

    out = case["root"] / "seq_full"
    res = reconstruct(case["session"], case["rig"], case["template"], out, _options(case))
    return out, res


# ----------------------------------------------------------------------------------------- helpers


# ----------------------------------------------------------------------------------------- tests
def test_reconstruct_writes_the_sequence_layout(case, full_run):
    from hmdo_geom.fileio import read_json
    from hmdo_geom.mesh.io import load_mesh

    out, res = full_run
    assert res.frames == list(range(N_FRAMES))
    template = load_mesh(case["template"] / "template.ply")
    for k in range(N_FRAMES):
        assert (out / "hand" / f"{k:06d}.ply").is_file()
        obj = load_mesh(out / "object" / f"{k:06d}.ply")
        np.testing.assert_array_equal(obj.faces, template.faces)  # template topology
        for ext in (".npz", ".ply", ".png"):
            assert (out / "contact" / f"{k:06d}{ext}").is_file()
        for cam in read_json(case["rig"])["cameras"]:
            assert (out / "masks" / cam["name"] / f"{k:06d}.png").is_file()
    poses = read_json(out / "poses.json")
    assert poses["frame_of"] == "world_from_object" and len(poses["frames"]) == N_FRAMES
    man = read_json(out / "manifest.json")
    assert man["complete"] and set(man["provenance"]["inputs"]) >= {str(case["rig"]), str(case["keypoints"])}
    assert man["provenance"]["versions"]["numpy"] == np.__version__
    pipe = read_json(out / "reports" / "pipeline.json")
    for stage in ("hand", "masks", "object_pose", "deform"):
        rec = pipe["runs"][-1]["stages"][stage]
        assert rec["computed"] == N_FRAMES and rec["seconds_per_frame"] > 0, stage
    for name in ("hand.json", "object_pose.json", "deform.json"):
        assert (out / "reports" / name).is_file()


def test_a_run_killed_in_every_stage_resumes_to_the_same_result(case, full_run, same_outputs):
    from hmdo_geom.fileio import read_json
    from hmdo_geom.pipeline import reconstruct

    class Kill(Exception):
        pass

    out = case["root"] / "seq_killed"
    kills = [("hand", 1), ("masks", 5), ("object_pose", 1), ("deform", 2)]
    for stage, at in kills:
        def progress(s, done, total, stage=stage, at=at):
            if s == stage and done == at:
                raise Kill(f"{stage} {done}/{total}")

        with pytest.raises(Kill):
            reconstruct(case["session"], case["rig"], case["template"], out, _options(case), progress=progress)
    res = reconstruct(case["session"], case["rig"], case["template"], out, _options(case))
    # the last run kept what the interrupted ones finished: poses of frame 0, deformations of frames 0-1
    assert res.stages["object_pose"]["kept"] >= 1 and res.stages["deform"]["kept"] == 2
    runs = read_json(out / "reports" / "pipeline.json")["runs"]
    assert [r["status"] for r in runs] == ["interrupted"] * len(kills) + ["complete"]
    assert same_outputs(full_run[0], out) > 20


def test_evaluate_numbers_are_finite_and_sane(case, full_run, capsys):
    out, _ = full_run
    js = case["root"] / "eval.json"
    assert main(["evaluate", str(out), "--truth", str(case["session"]), "--json", str(js)]) == 0
    table = capsys.readouterr().out
    assert "| hand joint error (16 joints, MPJPE) |" in table
    s = json.loads(js.read_text())["summary"]
    # the simulated detector's 2 px noise at 256×192 over 4 views: the hand lands within a centimetre
    assert 0 < s["hand_joint_error_mm"] < 10.0
    assert 0 <= s["pose_rotation_error_deg"] < 10.0 and 0 <= s["pose_translation_error_mm"] < 10.0
    assert 0.8 < s["miou"] <= 1.0 and set(s["miou_per_view"]) == {"cam_00", "cam_01", "cam_02", "cam_03"}
    assert 0 < s["vertex_error_mm"] < 10.0
    for key in ("intersection_cm3", "penetration_mm", "hand_jitter_mm_s2", "object_jitter_mm_s2"):
        assert np.isfinite(s[key]) and s[key] >= 0, key
    assert 0 <= s["contact_ratio"] <= 1 and s["contact_ratio_truth"] > 0


def test_report_flags_and_html(case, full_run):
    from hmdo_geom.fileio import read_image, read_json
    from hmdo_geom.report import write_report

    out, _ = full_run
    rep = write_report(out, case["session"], case["rig"])
    doc = read_json(out / "report.json")
    assert [f["frame"] for f in doc["frames"]] == list(range(N_FRAMES))
    assert rep["n_flagged"] == sum(bool(f["flags"]) for f in doc["frames"])
    html = (out / "report.html").read_text()
    assert "<img" in html and "frame" in html
    for img in doc["images"]:
        assert read_image(out / img).ndim == 3


def test_reconstruct_cli_bad_inputs_give_one_line(case, tmp_path, capsys):
    from hmdo_geom.fileio import write_json
    from hmdo_geom.mesh.io import load_mesh, save_mesh
    from hmdo_geom.rig import load_rig, rig_to_dict

    base = ["reconstruct", str(case["session"]), "--template", str(case["template"]), "--keypoints",
            str(case["keypoints"]), "--out", str(tmp_path / "seq")]

    def fails(argv, *words):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("hmdo: error:"), err
        for w in words:
            assert w in err, err
        assert not (tmp_path / "seq").exists()  # nothing written before the inputs were checked

    d = rig_to_dict(load_rig(case["rig"]))
    d["cameras"] = d["cameras"][:3]
    write_json(tmp_path / "rig3.json", d)
    fails(base + ["--rig", str(tmp_path / "rig3.json")], "cam_03")
    # a template with a hole (not watertight)
    mesh = load_mesh(case["template"] / "template.ply")
    holed = tmp_path / "holed"
    holed.mkdir()
    save_mesh(holed / "template.ply", mesh.copy_with(faces=mesh.faces[1:]))
    shutil.copy(case["template"] / "graph.npz", holed / "graph.npz")
    argv = base + ["--rig", str(case["rig"])]
    fails([a if a != str(case["template"]) else str(holed) for a in argv], "template.ply")
    # an unreadable frame
    broken = tmp_path / "session"
    shutil.copytree(case["session"] / "cams", broken / "cams")
    shutil.copy(case["session"] / "manifest.json", broken / "manifest.json")
    (broken / "cams" / "cam_01" / "000002.png").write_bytes(b"not an image")
    fails([a if a != str(case["session"]) else str(broken) for a in argv], "000002.png")
    fails(argv + ["--frames", "7:9"], "frames")
    fails(argv + ["--masks", str(tmp_path / "nomasks")], "nomasks")


def test_reconstruct_cli_with_the_simulated_detector(case, tmp_path):
    from hmdo_geom.hand.kp2d import read_kp2d

    out = tmp_path / "seq"
    argv = ["reconstruct", str(case["session"]), "--rig", str(case["rig"]), "--template", str(case["template"]),
            "--out", str(out), "--detector", "simulated", "--masks", str(case["session"] / "truth" / "masks"),
            "--hand-model", str(case["hand_model"]), "--frames", "1:3", "--population", "40", "--generations", "3",
            "--tracking-population", "30", "--deform-iterations", "1", "--no-deform-metrics"]
    assert main(argv) == 0
    # the CLI's detector is the plug-in's default (the honest model; the session's own kp2d.json is the oracle's,
    # see case): the same seed reproduces simulate_session_keypoints
    from hmdo_geom.synth.keypoints import simulate_session_keypoints

    mine, theirs = read_kp2d(out / "kp2d.json"), simulate_session_keypoints(case["session"], seed=0)
    np.testing.assert_array_equal(mine.points, theirs.points)
    assert sorted(p.name for p in (out / "object").glob("*.ply")) == ["000001.ply", "000002.ply"]
    assert (out / "report.json").is_file() and (out / "report.html").is_file()
    # a rerun with other options into the same folder is refused before any work
    assert main(argv + ["--deform-iterations", "2"]) == 2


def _cli_argv(case, out: Path) -> list[str]:
    return ["reconstruct", str(case["session"]), "--rig", str(case["rig"]), "--template", str(case["template"]),
            "--out", str(out), "--keypoints", str(case["keypoints"]), "--hand-model", str(case["hand_model"]),
            "--population", "60", "--generations", "5", "--tracking-population", "40", "--deform-iterations", "2",
            "--no-deform-metrics", "--overlays", "1", "--no-report"]  # the options of _options()


@pytest.fixture(scope="module")
def full_run_cli(case):
    """An uninterrupted run of the command in a fresh interpreter (the reference of the kill -9 tests).

    The killed and the resumed runs are fresh interpreters too: a run inside this test process can differ
    from one in a new process in the last bit of some coordinates (seen once, on a clean clone, after the
    whole suite had run in the same process), which is not what these tests are about.
    """
    out = case["root"] / "seq_full_cli"
    subprocess.run([sys.executable, "-m", "hmdo_geom.cli", "-q", *_cli_argv(case, out)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return out


@pytest.mark.parametrize("trigger", ["poses.json", "reports/deform.json"])
def test_kill_9_then_rerun_gives_the_same_result(case, full_run_cli, tmp_path, trigger, same_outputs):
    """SIGKILL as soon as the pose (deform) stage has written its first frame, then rerun."""
    out = tmp_path / "seq"
    cmd = [sys.executable, "-m", "hmdo_geom.cli", "-q", *_cli_argv(case, out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not (out / trigger).is_file() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        proc.kill()
        proc.wait()
    assert (out / trigger).is_file() and not (out / "object" / "000002.ply").is_file()
    assert subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode == 0
    assert same_outputs(full_run_cli, out) > 20


def test_quality_flags_from_stage_reports(tmp_path):
    """Hand-made stage reports: each threshold flags exactly the frame that crosses it."""
    from hmdo_geom.fileio import write_json
    from hmdo_geom.report import QualityOptions, quality_flags, write_report

    n = 12
    write_json(tmp_path / "reports" / "hand.json", {"frames": [
        {"frame": k, "hand": "right", "flags": ["hidden"] if k == 5 else [],
         "mean_reprojection_px": 12.0 if k == 1 else 2.0} for k in range(n)]})
    t = [[0.001 * k, 0.0, 0.1] for k in range(n)]
    t[3][0] += 0.02  # a 2 cm jump of the object at frame 3: acceleration ≈ 40 mm/frame² at 2, 3 and 4
    poses = [{"frame": k, "ok": True, "miou": 0.5 if k == 2 else 0.95, "R": np.eye(3), "t": t[k]} for k in range(n)]
    poses[6] = {"frame": 6, "ok": False, "reason": "no silhouette"}  # a failed search writes no R, t
    write_json(tmp_path / "poses.json", {"frame_of": "world_from_object", "frames": poses})
    write_json(tmp_path / "reports" / "deform.json", {"frames": [
        {"frame": k, "metrics": {"penetration_mm": 5.0 if k == 4 else 0.5}, "contact_map": {"max_mm": 1.0},
         # frame 7: the deformation left the contours 20 % farther from the masks than it found them
         "energies": {"silhouette": 120.0 if k == 7 else 90.0}, "energies_initial": {"silhouette": 100.0},
         # frame 8: scaled back to what the tracked hand supports
         "evidence": {"clamped": k == 8, "max_displacement_mm": 30.0, "allowed_mm": 20.0}}
        for k in range(n)]})
    rows = {r["frame"]: set(r["flags"]) for r in quality_flags(tmp_path, QualityOptions())}
    assert rows[0] == set()
    assert rows[1] == {"high_reprojection"}
    assert rows[2] == {"low_mask_iou", "object_jitter"}
    assert rows[3] == {"object_jitter"}
    assert rows[4] == {"residual_penetration", "object_jitter"}
    assert rows[5] == {"hand_hidden"} and rows[6] == {"no_pose"}
    assert rows[7] == {"deform_mask_disagreement"} and rows[8] == {"deform_overshoot"}
    assert all(rows[k] == set() for k in range(9, n))
    rep = write_report(tmp_path)  # no session: plots and the page, no overlays
    assert rep["n_flagged"] == 8 and (tmp_path / "report" / "miou.png").is_file()
