"""``hmdo template`` and ``hmdo synth scan`` from the shell: outputs, exit codes, one-line errors."""

from __future__ import annotations

import json

import numpy as np

from hmdo_geom.cli import main
from hmdo_geom.mesh.io import save_mesh
from hmdo_geom.mesh.trimesh import TriMesh


def _open_box() -> TriMesh:
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
                 dtype=np.float64) * 0.1
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
                  [2, 3, 7], [2, 7, 6]], dtype=np.int64)  # the x = 0 side is missing: one square hole
    return TriMesh(vertices=v, faces=f)


def test_repair_check_graph(tmp_path, capsys):
    src = save_mesh(tmp_path / "box.ply", _open_box())
    assert main(["template", "check", str(src)]) == 1
    out = json.loads(capsys.readouterr().out)
    assert not out["valid"] and any("boundary" in p for p in out["problems"])
    tpl = tmp_path / "tpl"
    assert main(["-q", "template", "repair", str(src), "--out", str(tpl), "--vertices", "800",
                 "--graph-nodes", "40"]) == 0
    rep = json.loads((tpl / "template.json").read_text())
    assert rep["valid"] and rep["topology_before"]["n_boundary_loops"] == 1 and rep["topology_after"]["genus"] == 0
    assert rep["provenance"]["tool"] == "hmdo template repair"
    capsys.readouterr()
    assert main(["template", "check", str(tpl)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["valid"] and out["graph"]["nodes"] == 40 and out["graph"]["matches_mesh"]
    assert main(["template", "graph", str(tpl), "--graph-nodes", "30"]) == 0
    with np.load(tpl / "graph.npz") as z:
        assert z["nodes"].shape == (30, 3)


def test_bad_inputs_exit_2(tmp_path, capsys):
    assert main(["template", "repair", str(tmp_path / "nope.ply"), "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hmdo: error:") and "nope.ply" in err[0]
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n")
    assert main(["template", "check", str(bad)]) == 2
    assert main(["template", "fuse", str(tmp_path), "--out", str(tmp_path / "f.ply")]) == 2
    assert main(["synth", "scan", "--doll", "unicorn", "--out", str(tmp_path / "s")]) == 2


def test_synth_scan_then_fuse(tmp_path):
    scan = tmp_path / "scan"
    assert main(["-q", "synth", "scan", "--doll", "rat", "--out", str(scan), "--n-frames", "6", "--size-px", "96", "72",
                 "--vertices", "6000"]) == 0
    assert len(list((scan / "depth").glob("*.png"))) == 6
    assert main(["-q", "template", "fuse", str(scan), "--out", str(tmp_path / "fused.ply"),
                 "--voxel-m", "0.005", "--weight-threshold", "1"]) == 0
    meta = json.loads((tmp_path / "fused.json").read_text())
    assert meta["pose_source"] == "given" and meta["n_faces"] > 100
