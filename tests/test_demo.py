"""``hmdo demo`` end to end at a reduced size: scan → template, board → calibrated rig (world from the ground
board), emulated-trigger capture → session, reconstruct → evaluate → export; then an identical resume.

6 cameras, a 3-frame take, 16 board frames, a 12-frame scan and a 3,000-vertex template (``make demo`` runs
10 cameras, 12 frames, 30 board frames, 32 scan frames, 9,000 vertices): about a minute and a half on 2 cores.
"""

from __future__ import annotations

import json

import pytest

from hmdo_geom.cli import main

SMALL = ["--n-frames", "3", "--cameras", "6", "--board-frames", "16", "--scan-frames", "12",
         "--template-vertices", "3000", "--graph-nodes", "100"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    assert main(["-q", "demo", "--out", str(out), *SMALL]) == 0
    return out


def test_the_demo_runs_every_stage_and_reports_its_accuracy(demo):
    d = json.loads((demo / "demo.json").read_text())
    steps = d["steps"]
    assert set(steps) >= {"scan", "fuse", "repair", "board", "calibrate", "plates", "capture", "reconstruct",
                          "evaluate", "export"}
    assert all(r["rc"] == 0 for n, r in steps.items() if n not in ("calib-check", "audit"))  # those two may warn
    s = d["summary"]
    t = s["template"]
    assert t["watertight"] and t["genus"] == 0 and 2500 < t["n_vertices"] < 3500
    assert t["to_truth_mean_mm"] < 2.0  # TSDF of a 12-frame scan at 3 mm voxels
    c = s["calibration"]  # absolute, in the table's frame: the ground board fixed the world
    assert c["max_rotation_deg"] < 1.0 and c["max_center_mm"] < 5.0 and c["rms_px"] < 0.3
    assert s["capture"]["frames"] == 3 and s["capture"]["cameras"] == 6 and s["capture"]["trigger pulses"] == 3
    r = s["reconstruction"]["summary"]
    # calibrated rig + scanned template + classical masks against the world's truth
    # MediaPipe on 6 views of 3 frames at 512×384, fitted through MediaPipe's keypoint definition
    # (hmdo_geom/hand/keypoint_definition.py): 5.4 mm measured; without the map (its landmarks a few mm from the
    # model's keypoints, the wrist ~1 cm) 7.5 mm, and a hand fitted to wrong detections is tens of mm off
    assert r["hand_joint_error_mm"] < 7.0
    assert r["pose_rotation_error_deg"] < 4.0 and r["pose_translation_error_mm"] < 5.0
    assert r["miou"] > 0.85
    assert r["truth_correspondence"]["mean_mm"] < 2.0 and r["vertex_error_mm"] < 6.0
    md = (demo / "demo.md").read_text()
    for head in ("## Template", "## Calibration", "## Capture audit", "## 2D hand keypoints",
                 "## Reconstruction against the truth"):
        assert head in md
    # the keypoints were detected on the captured images (the default detector), and demo.md says by what
    assert s["keypoints"]["detector"] == "mediapipe" and "Produced by **mediapipe**" in md
    assert json.loads((demo / "seq" / "kp2d.json").read_text())["backend"] == "mediapipe"
    seq = demo / "seq"
    assert (seq / "report.html").is_file() and (seq / "archive.npz").is_file()
    assert len(list((seq / "contact").glob("*.png"))) == 3 and len(list((seq / "export").glob("*.ply"))) == 3
    assert any((seq / "overlays").rglob("*.png"))
    # the reconstruction read the capture, not the world: its session is the emulated-trigger take
    man = json.loads((seq / "manifest.json").read_text())
    assert man["provenance"]["config"]["session"] == str(demo / "session")


def test_a_rerun_keeps_everything_and_other_options_are_refused(demo, capsys):
    poses = (demo / "seq" / "poses.json").read_bytes()
    template = (demo / "template" / "template.ply").read_bytes()
    assert main(["-q", "demo", "--out", str(demo), *SMALL, "--steps", "world,scan,fuse,repair,reconstruct"]) == 0
    assert (demo / "seq" / "poses.json").read_bytes() == poses
    assert (demo / "template" / "template.ply").read_bytes() == template
    capsys.readouterr()
    assert main(["-q", "demo", "--out", str(demo), "--n-frames", "4"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hmdo: error:") and "frames" in err and "\n" not in err
    assert main(["-q", "demo", "--out", str(demo), *SMALL, "--steps", "nope"]) == 2


def test_print_lists_the_chain(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--print"]) == 0
    script = capsys.readouterr().out
    for cmd in ("hmdo synth scan", "hmdo template repair", "hmdo calib charuco", "--world-frame 0",
                "hmdo capture record", "--trigger emulate", "hmdo reconstruct", "hmdo evaluate", "hmdo export"):
        assert cmd in script
    assert not (tmp_path / "d").exists()
