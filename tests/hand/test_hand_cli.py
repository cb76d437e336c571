"""``hmdo synth hand`` and the argument checks of ``hmdo synth sequence``."""

import numpy as np

from hmdo_geom.cli import main
from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.mesh.topology import topology_report


def test_synth_hand_writes_closed_left_hand(tmp_path):
    out = tmp_path / "hand.ply"
    assert main(["synth", "hand", "--out", str(out), "--side", "left"]) == 0
    mesh = load_mesh(out)
    rep = topology_report(mesh)
    assert rep.is_watertight and rep.genus == 0 and rep.n_components == 1
    assert 6000 < rep.n_vertices < 7600
    # the left hand's thumb points to -y (the right hand's to +y): most thumb-side mass is at y < 0
    assert np.mean(mesh.vertices[:, 1]) < 0.0


def test_synth_sequence_bad_input(tmp_path, capsys):
    assert main(["synth", "sequence", "--doll", "unicorn", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "unicorn" in err and err.count("\n") == 1
    assert main(["synth", "sequence", "--doll", "tiger", "--frames", "0", "--out", str(tmp_path / "s")]) == 2
