"""tools/reconstruct_sequence.sh on a tiny synthetic case (4 cameras, 256×192, 2 frames).

The script is the explicit-files chain of ``hmdo`` stages; this runs it as a lab would (reduced search
budgets) and checks that every stage wrote its files and that the result is close to the synthetic truth.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _hmdo(tmp_path) -> str:
    """The hmdo command (a wrapper that adds ``hmdo export`` until it is listed in COMMAND_GROUPS)."""
    import hmdo_geom.cli as cli

    if "hmdo_geom.archive_cli" in cli.COMMAND_GROUPS:
        return str(REPO / ".venv" / "bin" / "hmdo") if (REPO / ".venv" / "bin" / "hmdo").exists() else "hmdo"
    w = tmp_path / "hmdo"
    w.write_text(f"#!/usr/bin/env bash\nexec {sys.executable} -c 'import sys, hmdo_geom.cli as c; "
                 "c.COMMAND_GROUPS += (\"hmdo_geom.archive_cli\",); sys.exit(c.main(sys.argv[1:]))' \"$@\"\n")
    w.chmod(0o755)
    return str(w)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """What tools/capture_sequence.sh makes, built in-process (faster): session/ with truth/, template/."""
    from hmdo_geom.dataset import provenance, write_template
    from hmdo_geom.mesh.topology import topology_report
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.sequence import SequenceOptions, write_interaction_sequence
    from template_builder.graph import GraphOptions, build_deformation_graph

    root = tmp_path_factory.mktemp("tools")
    rig = make_rig(SynthRigOptions(n_cameras=4), seed=0)
    doll = make_doll("tiger", seed=0, target_vertices=6000)
    write_interaction_sequence(root / "session", rig, doll, seed=0,
                               options=SequenceOptions(n_frames=2, render=RenderOptions(scale=0.125)))
    graph = build_deformation_graph(doll, GraphOptions(n_nodes=120))
    write_template(root / "template", doll, topology_report(doll).to_dict(), graph=graph.to_npz_dict(),
                   prov=provenance("test: synthetic tiger template"))
    return root


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_reconstruct_sequence_script(tiny, tmp_path):
    from hmdo_geom.archive import read_archive

    env = {**os.environ, "HMDO": _hmdo(tmp_path), "POPULATION": "60", "GENERATIONS": "5",
           "TRACKING_POPULATION": "40", "DEFORM_ITERATIONS": "2"}
    script = str(REPO / "tools" / "reconstruct_sequence.sh")
    seq = tmp_path / "seq"
    session = tiny / "session"
    r = subprocess.run(["bash", script, str(session), str(session / "truth" / "rig.json"), str(tiny / "template"),
                        str(seq)], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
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
    r = subprocess.run(["bash", script, "only-one"], env=env, capture_output=True, text=True)
    assert r.returncode == 2 and "usage: tools/reconstruct_sequence.sh" in r.stdout
