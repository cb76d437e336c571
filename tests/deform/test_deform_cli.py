"""``hmdo object deform`` on a tiny synthetic case (sphere + box finger, 3 cameras) and its bad inputs."""

import json

import numpy as np
import pytest

from hmdo_geom.camera import Camera
from hmdo_geom.cli import main
from hmdo_geom.dataset import SessionManifest, provenance, write_session_manifest, write_template
from hmdo_geom.fileio import write_json, write_png
from hmdo_geom.mesh.io import load_mesh, save_mesh
from hmdo_geom.mesh.primitives import box, icosphere
from hmdo_geom.mesh.topology import topology_report
from hmdo_geom.metrics import intersection_volume_cm3, render_silhouette
from hmdo_geom.rig import Rig, save_rig
from hmdo_geom.transforms import look_at, rotvec_to_matrix
from template_builder.graph import GraphOptions, build_deformation_graph

N_FRAMES = 3
CENTRE = np.array([0.0, 0.0, 0.06])


def _pose(k):
    return rotvec_to_matrix(np.array([0.0, 0.0, 0.2 * k])), CENTRE.copy()


def _finger(k):
    """Frame 0: 2 cm away; frame 1: 6 mm into the sphere along +x; frame 2: no hand file."""
    depth = {0: -0.02, 1: 0.006}[k]
    return box((0.03, 0.015, 0.015), center=tuple(CENTRE + [0.05 + 0.015 - depth, 0.0, 0.0]))


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    root = tmp_path_factory.mktemp("deform_cli")
    sphere = icosphere(0.05, 4)
    K = np.array([[200.0, 0, 80], [0, 200, 60], [0, 0, 1]])
    cams = []
    for i, eye in enumerate([(0.5, 0.1, 0.3), (-0.1, 0.5, 0.25), (0.3, -0.45, 0.4)]):
        R, t = look_at(np.array(eye), CENTRE)
        cams.append(Camera(name=f"cam_{i}", K=K, dist=np.zeros(5), size_wh=(160, 120), R=R, t=t))
    rig = Rig(name="tiny", cameras=tuple(cams))
    save_rig(root / "rig.json", rig)
    session = root / "session"
    write_session_manifest(session, SessionManifest(rig_name="tiny", fps=30.0, n_frames=N_FRAMES,
                                                    cameras=[{"name": c.name, "serial": ""} for c in cams]))
    for c in cams:
        for k in range(N_FRAMES):
            write_png(session / "cams" / c.name / f"{k:06d}.png", np.zeros((120, 160, 3), np.uint8))
    graph = build_deformation_graph(sphere, GraphOptions(n_nodes=120))
    write_template(root / "template", sphere, topology_report(sphere).to_dict(), graph=graph.to_npz_dict(),
                   prov=provenance("test"))
    seq = root / "seq"
    write_json(seq / "poses.json", {"frame_of": "world_from_object", "units": "metres", "frames": [
        {"frame": k, "R": _pose(k)[0], "t": _pose(k)[1]} for k in range(N_FRAMES)]})
    for k in (0, 1):
        save_mesh(seq / "hand" / f"{k:06d}.ply", _finger(k))
    masks = root / "masks"  # the rigid sphere's hand-occluded silhouette (a stand-in for segmentation)
    for k in range(N_FRAMES):
        R, t = _pose(k)
        posed = sphere.transformed(R, t)
        for c in cams:
            m = render_silhouette(posed, c, occluder=_finger(k) if k < 2 else None)
            write_png(masks / c.name / f"{k:06d}.png", m.astype(np.uint8) * 255)
    return root, sphere


def _args(root, out, **over):
    a = {"--rig": root / "rig.json", "--template": root / "template", "--poses": root / "seq",
         "--hands": root / "seq", "--out": out, "--masks": root / "masks"}
    a.update(over)
    argv = ["object", "deform", str(root / "session")]
    for k, v in a.items():
        if v is not None:
            argv += [k, str(v)]
    return argv


def test_deform_writes_meshes_maps_and_report(case, capsys):
    root, sphere = case
    out = root / "out"
    assert main(_args(root, out) + ["--intersection"]) == 0
    rep = json.loads((out / "reports" / "deform.json").read_text())
    assert [f["frame"] for f in rep["frames"]] == [0, 1, 2]
    by = {f["frame"]: f for f in rep["frames"]}
    assert by[0]["reason"] == "no contact" and by[2]["reason"] == "no hand"
    assert by[1]["n_penetrating"] > 0 and by[1]["n_contour"] > 0
    assert by[1]["metrics"]["intersection_cm3"] < 0.3 * by[1]["metrics"]["intersection_cm3_rigid"]
    assert by[1]["metrics"]["penetration_mm"] < by[1]["metrics"]["penetration_mm_rigid"]
    assert by[1]["seconds_outputs"] > 0 and by[1]["cpu_seconds_outputs"] >= 0
    for k in (0, 2):  # untouched frames: exactly the rigidly posed template
        R, t = _pose(k)
        np.testing.assert_allclose(load_mesh(out / "object" / f"{k:06d}.ply").vertices, sphere.vertices @ R.T + t,
                                   atol=1e-12)
        assert np.abs(np.load(out / "contact" / f"{k:06d}.npz")["displacement_mm"]).max() < 1e-9
    m1 = load_mesh(out / "object" / "000001.ply")
    np.testing.assert_array_equal(m1.faces, sphere.faces)
    assert intersection_volume_cm3(m1, _finger(1)) < by[1]["metrics"]["intersection_cm3_rigid"]
    disp = np.load(out / "contact" / "000001.npz")["displacement_mm"]
    assert 2.0 < np.linalg.norm(disp, axis=1).max() < 10.0
    assert (out / "contact" / "000001.png").stat().st_size > 0 and (out / "contact" / "000001.ply").is_file()
    assert rep["provenance"]["tool"] == "hmdo object deform"
    assert all((out / "deform" / f"{k:06d}.npz").is_file() for k in range(N_FRAMES))  # the resume state
    # rerun: complete frames are kept
    stamp = (out / "object" / "000001.ply").stat().st_mtime_ns
    assert main(_args(root, out)) == 0
    assert (out / "object" / "000001.ply").stat().st_mtime_ns == stamp
    # by default the report carries the cheap penetration depth only (no voxelised volumes)
    cheap = root / "out_cheap"
    assert main(_args(root, cheap, **{"--frames": "1"})) == 0
    rec = json.loads((cheap / "reports" / "deform.json").read_text())["frames"][0]
    assert set(rec["metrics"]) == {"penetration_mm"}
    assert 0 <= rec["metrics"]["penetration_mm"] < by[1]["metrics"]["penetration_mm_rigid"]  # frame 1 on its own


def _fails(argv, capsys, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hmdo: error:"), err
    for n in needles:
        assert n in err[0], err[0]


def test_bad_inputs_exit_2_with_one_line(case, tmp_path, capsys):
    root, sphere = case
    # template without graph.npz: no silent rebuild
    bare = tmp_path / "bare"
    write_template(bare, sphere, {}, prov=provenance("test"))
    _fails(_args(root, tmp_path / "o1", **{"--template": bare}), capsys, "graph.npz", "hmdo template graph")
    # graph of another template
    other = tmp_path / "other"
    small = icosphere(0.05, 3)
    write_template(other, sphere, {}, graph=build_deformation_graph(small, GraphOptions(n_nodes=40)).to_npz_dict(),
                   prov=provenance("test"))
    _fails(_args(root, tmp_path / "o2", **{"--template": other}), capsys, "topology")
    # a hand with a hole
    hands = tmp_path / "hands"
    f = _finger(1)
    save_mesh(hands / "hand" / "000001.ply", f.copy_with(faces=f.faces[1:]))
    _fails(_args(root, tmp_path / "o3", **{"--hands": hands, "--frames": "1"}), capsys, "watertight",
           "000001.ply")
    # missing poses, bad terms
    _fails(_args(root, tmp_path / "o4", **{"--poses": tmp_path}), capsys, "poses.json")
    _fails(_args(root, tmp_path / "o5") + ["--terms", "contact,bogus"], capsys, "--terms")
    _fails(_args(root, tmp_path / "o6") + ["--weights", "1,2"], capsys, "--weights")


def test_help_has_example(capsys):
    with pytest.raises(SystemExit):
        main(["object", "deform", "--help"])
    assert "example:" in capsys.readouterr().out
