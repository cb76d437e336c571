"""A deformation run interrupted at a frame and restarted gives the outputs of an uninterrupted run."""

import numpy as np
import pytest

from hmdo_geom.camera import Camera
from hmdo_geom.dataset import SessionManifest, provenance, write_session_manifest, write_template
from hmdo_geom.deform.track import SequenceDeformOptions, deform_sequence, load_state, state_path
from hmdo_geom.fileio import write_json, write_png
from hmdo_geom.mesh.io import load_mesh, save_mesh
from hmdo_geom.mesh.primitives import box, icosphere
from hmdo_geom.mesh.topology import topology_report
from hmdo_geom.rig import Rig, save_rig
from hmdo_geom.transforms import look_at, rotvec_to_matrix
from template_builder.graph import GraphOptions, build_deformation_graph

N_FRAMES = 4
CENTRE = np.array([0.0, 0.0, 0.06])
DEPTH = (0.003, 0.005, 0.007, 0.008)  # a finger pressing deeper frame after frame (every frame in contact)


def _pose(k):
    return rotvec_to_matrix(np.array([0.0, 0.0, 0.1 * k])), CENTRE.copy()


def _finger(k):
    return box((0.03, 0.015, 0.015), center=tuple(CENTRE + [0.05 + 0.015 - DEPTH[k], 0.002 * k, 0.0]))


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    root = tmp_path_factory.mktemp("deform_resume")
    sphere = icosphere(0.05, 3)
    K = np.array([[150.0, 0, 60], [0, 150, 45], [0, 0, 1]])
    R, t = look_at(np.array([0.5, 0.1, 0.3]), CENTRE)
    cam = Camera(name="cam_0", K=K, dist=np.zeros(5), size_wh=(120, 90), R=R, t=t)
    save_rig(root / "rig.json", Rig(name="tiny", cameras=(cam,)))
    write_session_manifest(root / "session", SessionManifest(rig_name="tiny", fps=30.0, n_frames=N_FRAMES,
                                                             cameras=[{"name": cam.name, "serial": ""}]))
    for k in range(N_FRAMES):
        write_png(root / "session" / "cams" / cam.name / f"{k:06d}.png", np.zeros((90, 120, 3), np.uint8))
    graph = build_deformation_graph(sphere, GraphOptions(n_nodes=80))
    write_template(root / "template", sphere, topology_report(sphere).to_dict(), graph=graph.to_npz_dict(),
                   prov=provenance("test"))
    seq = root / "seq"
    write_json(seq / "poses.json", {"frame_of": "world_from_object", "units": "metres", "frames": [
        {"frame": k, "R": _pose(k)[0], "t": _pose(k)[1]} for k in range(N_FRAMES)]})
    for k in range(N_FRAMES):
        save_mesh(seq / "hand" / f"{k:06d}.ply", _finger(k))
    return root


class _Interrupt(Exception):
    pass


def _run(root, out, stop_after=None, options=None):
    def progress(done, total):
        if stop_after is not None and done == stop_after:
            raise _Interrupt

    return deform_sequence(root / "session", root / "rig.json", root / "template", root / "seq", root / "seq", out,
                           options=options or SequenceDeformOptions(metrics=False), progress=progress)


def _outputs(out, k):
    return (load_mesh(out / "object" / f"{k:06d}.ply").vertices, np.load(out / "contact" / f"{k:06d}.npz")
            ["displacement_mm"], np.load(state_path(out, k))["params"])


@pytest.mark.parametrize("stop_after", [1, 2])
def test_interrupted_run_resumes_identically(case, tmp_path, stop_after):
    whole = tmp_path / "whole"
    rep = _run(case, whole)
    assert all(f["n_iterations"] > 0 for f in rep["frames"])  # every frame solved (a warm start each time)
    resumed = tmp_path / "resumed"
    with pytest.raises(_Interrupt):
        _run(case, resumed, stop_after=stop_after)
    assert not (resumed / "object" / f"{stop_after:06d}.ply").exists()
    rep2 = _run(case, resumed)
    assert [f["frame"] for f in rep2["frames"]] == list(range(N_FRAMES))
    for k in range(N_FRAMES):
        for a, b in zip(_outputs(whole, k), _outputs(resumed, k), strict=True):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    # the frames after the interruption differ when the previous frame's state is lost (the test can fail)
    cold = tmp_path / "cold"
    with pytest.raises(_Interrupt):
        _run(case, cold, stop_after=stop_after)
    state_path(cold, stop_after - 1).unlink()
    _run(case, cold)
    diff = np.abs(_outputs(cold, stop_after)[2] - _outputs(whole, stop_after)[2]).max()
    # anchored targets make the solution depend little on the warm start (measured 1.5e-7 and above), but
    # 100× more than the 1e-9 the resumed run is held to
    assert diff > 1e-7


def test_state_round_trip_and_mismatch(case, tmp_path):
    out = tmp_path / "out"
    _run(case, out)
    st = load_state(out, 1, _pose(1), n_nodes=80, n_vertices=642)
    assert st is not None and st.n_iterations > 0 and st.params.shape == (80, 12)
    np.testing.assert_allclose(st.vertices, load_mesh(out / "object" / "000001.ply").vertices, atol=1e-9)
    assert load_state(out, 9, _pose(1), n_nodes=80, n_vertices=642) is None
    with pytest.raises(ValueError, match="another template"):
        load_state(out, 1, _pose(1), n_nodes=81, n_vertices=642)


def test_rerun_with_other_options_solves_again(case, tmp_path):
    """A folder written with other options is not taken as done (its frames would silently be the old ones)."""
    from hmdo_geom.deform.solver import DeformOptions

    out = tmp_path / "out"
    _run(case, out)
    before = _outputs(out, 1)[0]
    stamp = (out / "object" / "000001.ply").stat().st_mtime_ns
    _run(case, out)  # same options: every frame kept, not rewritten
    assert (out / "object" / "000001.ply").stat().st_mtime_ns == stamp
    other = SequenceDeformOptions(metrics=False, deform=DeformOptions(max_iterations=1))
    rep = _run(case, out, options=other)
    assert rep["config"]["deform"]["max_iterations"] == 1
    assert all(f["n_iterations"] <= 1 for f in rep["frames"])
    assert np.abs(_outputs(out, 1)[0] - before).max() > 1e-6
