"""Every tools/*.sh end to end, run as a user runs them (bash, exit code, the files they write), each at a tiny size
through its own arguments and environment knobs.

tools/capture_sequence.sh (4 cameras, 256×192, 2 frames) makes the session and template that
tools/reconstruct_sequence.sh then reconstructs (reduced search budgets); tools/build_template.sh scans 8 frames at
160×120 into a 3,000-vertex template; tools/calibrate_rig.sh calibrates 4 cameras from 20 board frames at 512×384;
tools/capture_demo.sh records 8 frames (and its fault case); tools/demo.sh prints the demo's chain and runs its first
step (``hmdo demo`` itself: tests/test_demo.py). No script may use a deprecated flag spelling.
"""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = REPO / ".venv" / "bin"

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def _env(**knobs) -> dict:
    """The scripts' environment: ``HMDO`` (the scripts' own lookup) and the venv on ``PATH`` (for the scripts that
    call ``hmdo`` directly), plus size knobs."""
    env = {**os.environ, **{k: str(v) for k, v in knobs.items()}}
    if (VENV_BIN / "hmdo").exists():
        env["HMDO"] = str(VENV_BIN / "hmdo")
        env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


def _run(script: str, *args, env: dict, codes=(0,)) -> subprocess.CompletedProcess:
    """Run ``tools/<script>`` with bash; its exit code must be in ``codes`` and no flag it uses deprecated."""
    r = subprocess.run(["bash", str(REPO / "tools" / script), *map(str, args)], env=env, capture_output=True,
                       text=True)
    assert r.returncode in codes, f"{script}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    assert "is deprecated" not in r.stderr, [ln for ln in r.stderr.splitlines() if "is deprecated" in ln]
    return r


def _valid_template(folder: Path) -> dict:
    """The template's ``check.json`` (what ``hmdo template check`` printed): a watertight genus-0 mesh."""
    chk = json.loads((folder / "check.json").read_text())
    assert chk["valid"] and chk["is_watertight"] and chk["genus"] == 0 and chk["n_components"] == 1, chk
    assert (folder / "template.ply").is_file() and (folder / "graph.npz").is_file()
    return chk


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    """tools/capture_sequence.sh at 4 cameras, scale 1/8 (256×192), 2 frames: OUT/session, OUT/template."""
    out = tmp_path_factory.mktemp("capture_sequence") / "out"
    r = _run("capture_sequence.sh", out, "tiger", "squeeze", 2,
             env=_env(CAMERAS=4, SCALE=0.125, GRAPH_NODES=120))
    return out, r


def test_capture_sequence_script(captured):
    from hmdo_geom.dataset import read_session
    from hmdo_geom.rig import load_rig

    out, r = captured
    s = read_session(out / "session")
    assert s.n_frames == 2 and len(s.camera_names) == 4 and s.has_truth
    assert s.image(s.camera_names[0], 1).shape[:2] == (192, 256)
    assert len(load_rig(out / "rig.json")) == 4 and (out / "session" / "truth" / "rig.json").is_file()
    assert (out / "session" / "kp2d.json").is_file() and (out / "session" / "truth" / "contact.json").is_file()
    chk = _valid_template(out / "template")
    truth = json.loads((out / "session" / "truth" / "contact.json").read_text())
    assert len(truth["frames"]) == 2 and chk["n_vertices"] > 6000  # the truth's own shape, not remeshed
    assert "session: " in r.stdout


def test_reconstruct_sequence_script(captured, tmp_path):
    from hmdo_geom.archive import read_archive

    out, _ = captured
    env = _env(POPULATION=60, GENERATIONS=5, TRACKING_POPULATION=40, DEFORM_ITERATIONS=2)
    seq = tmp_path / "seq"
    session = out / "session"
    _run("reconstruct_sequence.sh", session, session / "truth" / "rig.json", out / "template", seq, env=env)
    for rel in ("kp2d.json", "hand/track.json", "hand/000001.ply", "masks/cam_03/000001.png", "poses.json",
                "object/000001.ply", "contact/000001.npz", "evaluation.json", "export/000001.ply"):
        assert (seq / rel).is_file(), rel
    summary = json.loads((seq / "evaluation.json").read_text())["summary"]
    # loose bounds of a working chain at 256×192 with reduced budgets (the stage tests hold the tight ones)
    assert summary["hand_joint_error_mm"] < 15.0
    assert summary["pose_rotation_error_deg"] < 5.0 and summary["pose_translation_error_mm"] < 10.0
    assert summary["miou"] > 0.8
    arc = read_archive(seq / "archive.npz")
    assert arc["frames"].tolist() == [0, 1] and arc["metadata"]["hands"] == ["right"]
    assert np.isfinite(arc["object_vertices"]).all() and np.isfinite(arc["hand_right_vertices"]).all()
    assert arc["image_paths"].shape == (4, 2) and arc["template_vertices"].shape == arc["object_vertices"].shape[1:]
    # wrong argument count: the usage, exit 2
    r = _run("reconstruct_sequence.sh", "only-one", env=env, codes=(2,))
    assert "usage: tools/reconstruct_sequence.sh" in r.stdout


def test_build_template_script(tmp_path):
    out = tmp_path / "bt"
    r = _run("build_template.sh", "tiger", out, 8, env=_env(SIZE_PX="160 120", VERTICES=3000, GRAPH_NODES=100))
    assert len(list((out / "scan").rglob("*.png"))) >= 8 and (out / "fused.ply").is_file()
    chk = _valid_template(out / "template")
    assert 2500 < chk["n_vertices"] < 3500  # VERTICES reached the remesher
    with np.load(out / "template" / "graph.npz") as g:
        assert g["nodes"].shape == (100, 3)  # GRAPH_NODES reached the graph
    assert f"template: {out}/template" in r.stdout


def test_calibrate_rig_script(tmp_path):
    from hmdo_geom.rig import load_rig

    out = tmp_path / "cal"
    tol = {"max_rotation_deg": 1.0, "max_center_mm": 5.0, "max_abs_focal_pct": 1.0}
    check_args = f"--max-rotation-deg {tol['max_rotation_deg']} --max-center-mm {tol['max_center_mm']} " \
                 f"--max-focal-pct {tol['max_abs_focal_pct']}"
    _run("calibrate_rig.sh", out, env=_env(CAMERAS=4, FRAMES=20, SCALE=0.25, BA="pycolmap", CHECK_ARGS=check_args))
    rig = load_rig(out / "calib" / "rig.json")
    assert len(rig) == 4 and len(load_rig(out / "calib" / "rig_from_easymocap.json")) == 4
    check = json.loads((out / "check.json").read_text())  # written by the script's own `hmdo calib check`
    truth = check["against_truth"]
    for k, limit in tol.items():
        assert truth[k] <= limit, (k, truth[k])
    assert check["rms_px"] < 0.5 and len(check["per_camera"]) == 4


def test_capture_demo_script(tmp_path):
    out = tmp_path / "cd"
    # its first audit may fail the emulated trigger's timing on a loaded machine (exit 1); the fault case must not
    r = _run("capture_demo.sh", out, env=_env(DEMO_FRAMES=8), codes=(0, 1))
    audit = json.loads((out / "audit.json").read_text())
    assert audit["n_frames"] == 8 and len(audit["cameras"]) == 10
    assert r.returncode == (0 if audit["ok"] else 1)
    assert (out / "session" / "manifest.json").is_file() and (out / "session_fault" / "manifest.json").is_file()
    assert "record exit 1 (expected 1)" in r.stdout and "audit exit 1 (expected 1)" in r.stdout
    assert "the fault was not caught" not in r.stderr and "capture demo done" in r.stdout


def test_demo_script(tmp_path):
    from hmdo_geom.rig import load_rig

    out = tmp_path / "demo"
    r = _run("demo.sh", out, "--print", env=_env())
    assert r.stdout.startswith("#!/usr/bin/env bash")
    assert f"hmdo synth rig --cameras 10 --seed 0 --out {out}" in r.stdout
    for step in ("template repair", "calib charuco", "capture record", "reconstruct", "evaluate", "export"):
        assert f"\nhmdo {step} " in r.stdout, step
    script = tmp_path / "demo_chain.sh"
    script.write_text(r.stdout)
    assert subprocess.run(["bash", "-n", str(script)]).returncode == 0  # a valid bash script
    assert not out.exists()  # --print runs nothing
    # the cheapest real run: its first step, through the options the script passes on
    _run("demo.sh", out, "--steps", "rig", "--cameras", 4, env=_env())
    assert len(load_rig(out / "rig_true.json")) == 4 and (out / "demo.json").is_file()
