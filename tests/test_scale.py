"""Dask scale-out on a two-worker local cluster: the same outputs as serial runs, failures by name, resumption.

The sessions: 4 cameras at 1/8 of the paper's resolution (256×192), 2 frames of the tiger doll (a squeeze,
seed 0, and a poke, seed 1), the simulated-detector keypoints; one template for both (the same doll). The
pose search and deformation run with reduced budgets, as in ``tests/test_pipeline.py``.

Covered: many sessions with one failing (reported by name, the others equal to serial runs), a rerun that
resumes with nothing recomputed; one session with ``--workers`` (MediaPipe detection and segmentation as
tasks, then the pipeline: equal to the serial run, and a rerun identical); one session on an existing
cluster (``--scheduler``); chunked segmentation and chunked MediaPipe detection each equal to one process.
MediaPipe finds a hand in few of these tiny renders (one view of eight), so the detection's equality is also
checked on real photographs (``../shared/data/hands``) arranged as a three-camera session.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from hmdo_geom.cli import main  # noqa: E402

N_FRAMES = 2
ARGS = ["--population", "40", "--generations", "3", "--tracking-population", "30", "--deform-iterations", "1",
        "--no-deform-metrics", "--overlays", "1", "--no-report"]


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    from hmdo_geom.dataset import provenance, write_template
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.mesh.topology import topology_report
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.sequence import InteractionForm, SequenceOptions, write_interaction_sequence
    from template_builder.graph import GraphOptions, build_deformation_graph

    root = tmp_path_factory.mktemp("scale")
    model = HandModel.build("right")
    model.save(root / "hand.npz")
    rig = make_rig(SynthRigOptions(n_cameras=4), seed=0)
    doll = make_doll("tiger", seed=0, target_vertices=6000)
    sessions = []
    for seed, form in enumerate((InteractionForm.SQUEEZE, InteractionForm.POKE)):
        s = root / "sessions" / f"tiger_{form.value}"
        write_interaction_sequence(s, rig, doll, hand=model, seed=seed,
                                   options=SequenceOptions(form=form, n_frames=N_FRAMES,
                                                           render=RenderOptions(scale=0.125)))
        sessions.append(s)
    graph = build_deformation_graph(doll, GraphOptions(n_nodes=80))
    write_template(root / "template", doll, topology_report(doll).to_dict(), graph=graph.to_npz_dict(),
                   prov=provenance("test: synthetic tiger template"))
    return {"root": root, "sessions": sessions, "template": root / "template", "hand_model": root / "hand.npz"}


@pytest.fixture(scope="module")
def client():
    from hmdo_geom.scale import close_client, make_client

    c = make_client(workers=2)
    yield c
    close_client(c)


def _options(case, session: Path):
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions

    return ReconstructOptions(keypoints=session / "kp2d.json", hand_model=case["hand_model"], segment="classical",
                              pose=PoseSearchOptions(population=40, iterations=3, tracking_population=30),
                              deform=SequenceDeformOptions(deform=DeformOptions(max_iterations=1), metrics=False),
                              overlay_frames=1)


def _jobs(case, out_root: Path, sessions=None):
    from hmdo_geom.scale import SessionJob

    sessions = case["sessions"] if sessions is None else sessions
    return [SessionJob(session=s, rig=s / "truth" / "rig.json", template=case["template"], out=out_root / s.name,
                       options=_options(case, s)) for s in sessions]


@pytest.fixture(scope="module")
def serial(case):
    """The sessions one after the other on a one-worker cluster: fresh interpreters, as the two workers are.

    (A run inside this test process, after the whole suite has run in it, once differed from a fresh
    interpreter's in the last bit of some hand-mesh coordinates; that is not what these tests are about.)
    """
    from hmdo_geom.scale import reconstruct_many

    out = case["root"] / "serial"
    statuses = reconstruct_many(_jobs(case, out), workers=1)
    assert all(s.ok for s in statuses), [s.error for s in statuses]
    return out


# ----------------------------------------------------------------------------------------- tests
def test_two_workers_equal_serial_and_a_failing_session_is_reported(case, serial, client, same_outputs):
    from hmdo_geom.scale import reconstruct_many, status_table

    out = case["root"] / "dask"
    missing = case["root"] / "sessions" / "no_such_session"
    jobs = _jobs(case, out, [case["sessions"][0], missing, case["sessions"][1]])
    seen = []
    statuses = reconstruct_many(jobs, client=client, progress=lambda st, d, n: seen.append((st.name, d, n)))
    assert [s.name for s in statuses] == ["tiger_squeeze", "no_such_session", "tiger_poke"]
    assert [s.ok for s in statuses] == [True, False, True]
    bad = statuses[1]
    assert "no_such_session" in bad.error and "\n" not in bad.error and bad.frames == 0
    for s in (statuses[0], statuses[2]):
        assert s.frames == N_FRAMES and s.worker is not None and s.worker.startswith("tcp://")
        assert s.stages["deform"]["computed"] == N_FRAMES
    assert sorted(d for _, d, _ in seen) == [1, 2, 3]
    for s in case["sessions"]:
        assert same_outputs(serial / s.name, out / s.name) > 10
    table = status_table(statuses)
    assert "| no_such_session | FAILED |" in table and table.count("| ok |") == 2
    # a rerun resumes: every frame of every stage kept, nothing recomputed
    again = reconstruct_many(jobs[::2], client=client)
    assert all(s.ok and s.stages["deform"]["computed"] == 0 and s.stages["object_pose"]["computed"] == 0
               for s in again)


def test_segmentation_in_chunks_equals_one_process(case, client, tmp_path):
    from hmdo_geom.dataset import TemplateLayout
    from hmdo_geom.fileio import read_image
    from hmdo_geom.scale import segment_distributed
    from hmdo_geom.segment.session import segment_session

    s = case["sessions"][0]
    tpl = TemplateLayout(case["template"]).mesh
    n = segment_distributed(client, s, tmp_path / "dask", range(N_FRAMES), template=tpl, chunk=1)
    segment_session(s, out=tmp_path / "one", frames=list(range(N_FRAMES)), template=tpl)
    pngs = sorted(p.relative_to(tmp_path / "one") for p in (tmp_path / "one").rglob("*.png"))
    assert n == len(pngs) == 4 * N_FRAMES
    for rel in pngs:
        np.testing.assert_array_equal(read_image(tmp_path / "dask" / rel, unchanged=True),
                                      read_image(tmp_path / "one" / rel, unchanged=True))
        assert read_image(tmp_path / "one" / rel, unchanged=True).any()  # not trivially equal: the doll is seen


def test_cli_many_sessions(case, serial, tmp_path, capsys, same_outputs):
    """``--out-root`` in-process (no cluster), `{session}` paths, a missing session: exit 1, the others done."""
    sessions = [str(s) for s in case["sessions"]]
    argv = ["-q", "reconstruct", *sessions, str(tmp_path / "nope"), "--rig", "{session}/truth/rig.json",
            "--template", str(case["template"]), "--out-root", str(tmp_path / "seqs"), "--hand-model",
            str(case["hand_model"]), *ARGS]
    assert main(argv) == 1
    out = capsys.readouterr().out
    assert "| nope | FAILED |" in out and out.count("| ok |") == 2
    for s in case["sessions"]:
        assert same_outputs(serial / s.name, tmp_path / "seqs" / s.name) > 10


def test_cli_rejects_bad_scale_arguments(case, tmp_path, capsys):
    base = ["reconstruct", *map(str, case["sessions"]), "--rig", "{session}/truth/rig.json", "--template",
            str(case["template"])]
    assert main(base + ["--out", str(tmp_path / "seq")]) == 2
    assert "--out-root" in capsys.readouterr().err
    assert main(base + ["--out-root", str(tmp_path / "r"), "--dask-workers", "0"]) == 2
    assert "--dask-workers" in capsys.readouterr().err
    assert main(base + ["--out-root", str(tmp_path / "r"), "--dask-workers", "2", "--threads", "0"]) == 2
    assert "--threads" in capsys.readouterr().err
    dup = [str(case["sessions"][0])] * 2
    assert main(["reconstruct", *dup, "--rig", "x.json", "--template", str(case["template"]), "--out-root",
                 str(tmp_path / "r")]) == 2
    assert "tiger_squeeze" in capsys.readouterr().err
    assert not (tmp_path / "r").exists() and not (tmp_path / "seq").exists()


def test_cli_one_session_segments_on_an_existing_cluster(case, serial, client, tmp_path, same_outputs):
    """``--scheduler ADDRESS`` with one session: its masks as Dask tasks, then the same sequence as serially."""
    s = case["sessions"][1]
    out = tmp_path / "seq"
    argv = ["-q", "reconstruct", str(s), "--rig", str(s / "truth" / "rig.json"), "--template", str(case["template"]),
            "--out", str(out), "--scheduler", client.scheduler.address, "--chunk", "1", "--hand-model",
            str(case["hand_model"]), *ARGS]
    assert main(argv) == 0
    from hmdo_geom.fileio import read_json

    masks = read_json(out / "reports" / "pipeline.json")["runs"][-1]["stages"]["masks"]
    assert masks["computed"] == 0 and masks["kept"] == N_FRAMES  # every view came from the cluster's tasks
    assert same_outputs(serial / s.name, out) > 10


def _mediapipe():
    from hmdo_geom.hand.detect.mediapipe_backend import mediapipe_available

    if not mediapipe_available():
        pytest.skip("mediapipe is not installed (make detect)")


def _stages(seq: Path) -> dict:
    from hmdo_geom.fileio import read_json

    return read_json(seq / "reports" / "pipeline.json")["runs"][-1]["stages"]


def test_cli_one_session_detects_and_segments_with_workers(case, tmp_path, same_outputs):
    """``--detector mediapipe --workers 2``: detection and segmentation as tasks, then the serial run's outputs."""
    _mediapipe()
    s = case["sessions"][0]
    base = ["-q", "reconstruct", str(s), "--rig", str(s / "truth" / "rig.json"), "--template", str(case["template"]),
            "--detector", "mediapipe", "--hand-model", str(case["hand_model"]), *ARGS]
    assert main([*base, "--out", str(tmp_path / "serial")]) == 0
    assert _stages(tmp_path / "serial")["keypoints"]["computed"] == N_FRAMES
    dask = [*base, "--out", str(tmp_path / "dask"), "--dask-workers", "2", "--chunk", "1"]
    assert main(dask) == 0
    st = _stages(tmp_path / "dask")
    # every frame's keypoints and every view's mask came from the cluster's tasks; the pipeline kept them
    assert st["keypoints"]["computed"] == 0 and st["keypoints"]["kept"] == N_FRAMES
    assert st["masks"]["computed"] == 0 and st["masks"]["kept"] == N_FRAMES
    assert same_outputs(tmp_path / "serial", tmp_path / "dask") > 10  # kp2d.json and masks included
    assert main(dask) == 0  # a rerun resumes: nothing recomputed, the same outputs
    assert all(rec["computed"] == 0 for rec in _stages(tmp_path / "dask").values())
    assert same_outputs(tmp_path / "serial", tmp_path / "dask") > 10


def _real_session(shared_data: Path, root: Path) -> Path:
    """Three cameras × 4 frames of real photographs (FreiHAND right hands, RHD left and right hands).

    Frame 3 holds right hands only, so a one-frame chunk of it lacks the left side the other chunks have.
    """
    import shutil

    hands = shared_data / "hands"
    free = sorted((hands / "freihand").glob("*.jpg"))
    rhd = [hands / "rhd" / n for n in ("00111.png", "11111.png", "01111.png", "11111.png")]
    for cam, files in (("cam_a", free[:4]), ("cam_b", free[4:]), ("cam_c", rhd)):
        (root / "cams" / cam).mkdir(parents=True)
        for k, f in enumerate(files):
            shutil.copy(f, root / "cams" / cam / f"{k:06d}{f.suffix}")
    return root


def test_detection_in_chunks_equals_one_process(shared_data, client, tmp_path):
    _mediapipe()
    from hmdo_geom.dataset import read_session
    from hmdo_geom.hand.detect.base import detect_images
    from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend
    from hmdo_geom.hand.kp2d import read_kp2d
    from hmdo_geom.scale import detect_distributed

    root = _real_session(shared_data, tmp_path / "real")
    order = ["cam_c", "cam_a", "cam_b"]  # a "rig" order other than the session's
    with MediaPipeBackend() as backend:
        ref = detect_images(backend, read_session(root)).for_cameras(order)
    assert ref.hands == ("right", "left") and ref.valid.any(axis=-1).sum() >= 8  # not trivially equal
    for chunk in (1, 3):
        kp = detect_distributed(client, root, tmp_path / f"kp_{chunk}.json", range(4), chunk=chunk, cameras=order)
        back = read_kp2d(tmp_path / f"kp_{chunk}.json")
        for got in (kp, back):
            assert got.cameras == tuple(order) and got.hands == ref.hands and got.backend == "mediapipe"
            np.testing.assert_array_equal(got.frames, ref.frames)
            np.testing.assert_array_equal(got.points, ref.points)  # NaN where missing on both sides
            np.testing.assert_array_equal(got.confidence, ref.confidence)


def test_merge_keypoints_of_chunks_with_other_hands():
    from hmdo_geom.hand.kp2d import Keypoints2D
    from hmdo_geom.scale import merge_keypoints

    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 100, (3, 2, 2, 21, 2))
    conf = rng.uniform(0.5, 1, (3, 2, 2, 21))
    pts[2, :, 1], conf[2, :, 1] = np.nan, 0.0  # frame 2: no left hand
    whole = Keypoints2D(frames=[4, 5, 6], cameras=("a", "b"), hands=("right", "left"), points=pts, confidence=conf,
                        backend="x")
    last = Keypoints2D(frames=[6], cameras=("a", "b"), hands=("right",), points=pts[2:, :, :1],
                       confidence=conf[2:, :, :1], backend="x")
    merged = merge_keypoints([last, whole.for_frames([4, 5])])  # any chunk order
    assert merged.hands == ("right", "left")
    np.testing.assert_array_equal(merged.frames, [4, 5, 6])
    np.testing.assert_array_equal(merged.points, whole.points)
    np.testing.assert_array_equal(merged.confidence, whole.confidence)
    with pytest.raises(ValueError, match="share frames"):
        merge_keypoints([whole, last])
    with pytest.raises(ValueError, match="cameras"):
        merge_keypoints([whole.for_frames([4]), last.for_cameras(["b", "a"])])


def test_worker_threads_are_limited(client):
    """Each local worker bounds its library threads to its share of the cores (2 workers: 1 core each here)."""
    from hmdo_geom.scale import default_threads

    def probe():
        import os

        import open3d

        return os.environ.get("OMP_NUM_THREADS"), open3d.utility.get_max_threads()

    want = default_threads(2)
    assert set(client.run(probe).values()) == {(str(want), want)}
