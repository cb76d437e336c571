"""The benchmark suite (``hmdo_geom.suite``, ``hmdo evaluate --suite``) on one tiny reconstructed sequence.

The session: 6 cameras at 1/8 of the paper's resolution (256×192), 3 frames of a squeeze of the tiger doll,
reconstructed by the pipeline with reduced budgets (as tests/test_pipeline.py does). The suite's re-runs at the
pipeline's own settings must reproduce the pipeline's results: the all-camera row of Table 1 is the pipeline's
track, the Table 2/4 reruns at its pose settings are its poses, Table 3's re-solved full model is its
deformation and the Initialization row is its rigidly posed template.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hmdo_geom.cli import main

N_FRAMES = 3
N_CAMERAS = 6
POSE = (60, 5, 40)  # first-frame population, generations; tracking population


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """ROOT/squeeze_tiger (the sequence, as `hmdo reconstruct --out-root ROOT` names it), its session, template."""
    from hmdo_geom.dataset import provenance, write_template
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.mesh.topology import topology_report
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions, reconstruct
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.sequence import MotionOptions, SequenceOptions, write_interaction_sequence
    from template_builder.graph import GraphOptions, build_deformation_graph

    root = tmp_path_factory.mktemp("suite")
    model = HandModel.build("right")
    model.save(root / "hand.npz")
    doll = make_doll("tiger", seed=0, target_vertices=6000)
    session = root / "sessions" / "squeeze_tiger"
    write_interaction_sequence(session, make_rig(SynthRigOptions(n_cameras=N_CAMERAS), seed=0), doll, hand=model,
                               seed=0, doll_name="tiger",
                               # a firm squeeze: the rigid template must still meet the *tracked* hand, ~5 mm off
                               options=SequenceOptions(n_frames=N_FRAMES, render=RenderOptions(scale=0.125),
                                                       motion=MotionOptions(press_depth=0.014)))
    graph = build_deformation_graph(doll, GraphOptions(n_nodes=100))
    write_template(root / "template", doll, topology_report(doll).to_dict(), graph=graph.to_npz_dict(),
                   prov=provenance("test: synthetic tiger template"))
    opts = ReconstructOptions(keypoints=session / "kp2d.json", hand_model=root / "hand.npz",
                              pose=PoseSearchOptions(population=POSE[0], iterations=POSE[1],
                                                     tracking_population=POSE[2]),
                              deform=SequenceDeformOptions(deform=DeformOptions(max_iterations=2), metrics=False),
                              overlay_frames=1)
    seqs = root / "seqs"
    reconstruct(session, session / "truth" / "rig.json", root / "template", seqs / session.name, opts)
    return {"root": root, "seqs": seqs, "seq": seqs / session.name, "session": session}


@pytest.fixture(scope="module")
def suite(case):
    from hmdo_geom.evaluate import evaluate_sequence
    from hmdo_geom.suite import SuiteOptions, evaluate_suite, find_pairs

    calls = []
    opts = SuiteOptions(views=(4, 6, 8), resolve_full=True, first_frame_settings=((POSE[0], POSE[1], "uniform"),),
                        tracking_settings=((POSE[2], 1),), workdir=case["root"] / "work")
    res = evaluate_suite(find_pairs(case["seqs"]), opts, progress=lambda m, d, n: calls.append((m, d, n)))
    return res, evaluate_sequence(case["seq"], case["session"])["summary"], calls


def _close(a, b, rel=1e-9):
    assert a is not None and b is not None
    assert a == pytest.approx(b, rel=rel, abs=1e-12)


def test_table1_every_camera_row_is_the_pipelines_track(suite):
    res, full, _ = suite
    t1 = res.sessions[0]["tables"]["1"]
    _close(t1[str(N_CAMERAS)]["keypoint_error_mm"], full["hand_keypoint_error_mm"])
    _close(t1[str(N_CAMERAS)]["joint_error_mm"], full["hand_joint_error_mm"])
    four = t1["4"]["cameras"]
    assert len(four) == 4 and len(set(four)) == 4 and "cam_00" in four  # a spread subset, from cam_00
    assert t1["8"]["n"] == 0 and "6 cameras" in t1["8"]["reason"]
    assert 0 < t1["4"]["keypoint_error_mm"] < 20 and t1["4"]["n"] == N_FRAMES


def test_tables_2_and_4_reruns_at_the_pipelines_settings_reproduce_its_poses(suite):
    res, full, _ = suite
    t2, t4 = res.sessions[0]["tables"]["2"], res.sessions[0]["tables"]["4"]
    own = next(r for r in t2.values() if r["pipeline"])
    rerun = next(r for r in t2.values() if not r["pipeline"])
    assert own["n"] == 1 and own["frames"][0]["frame"] == 0  # the first frame is the initial one
    for key in ("miou", "rotation_error_deg", "translation_error_mm"):
        _close(rerun[key], own[key])
    assert 0.8 < own["miou"] <= 1.0 and own["rotation_error_deg"] < 10 and own["seconds"] > 0
    raw = next(r for r in t4.values() if r["pipeline"] and r.get("raw"))
    rerun = next(r for r in t4.values() if not r["pipeline"])
    assert raw["n"] == rerun["n"] == N_FRAMES - 1
    for key in ("miou", "rotation_error_deg", "translation_error_mm"):
        _close(rerun[key], raw[key])
    # the written (smoothed) poses are the ones evaluate_sequence scores
    written = next(r for r in t4.values() if r["pipeline"] and not r.get("raw"))
    errs = [own["rotation_error_deg"]] + [f["rotation_error_deg"] for f in written["frames"]]
    _close(float(np.mean(errs)), full["pose_rotation_error_deg"])


def test_table3_rows_reproduce_the_pipeline_and_its_rigid_template(suite):
    res, full, _ = suite
    t3 = res.sessions[0]["tables"]["3"]
    assert list(t3) == ["Initialization", "E_cont", "+E_reg", "+E_rigid", "+E_temp", "+E_silh"]
    assert t3["+E_silh"]["source"] == "re-solved"
    for key in ("miou", "intersection_cm3", "vertex_error_mm", "contact_vertex_error_mm"):
        _close(t3["+E_silh"][key], full[key], rel=1e-6)
    _close(t3["Initialization"]["vertex_error_mm"], full["rigid_vertex_error_mm"], rel=1e-6)
    _close(t3["Initialization"]["contact_vertex_error_mm"], full["rigid_contact_vertex_error_mm"], rel=1e-6)
    for key in ("rigid_contact_vertex_error_mm", "posed_truth_contact_vertex_error_mm", "contact_frames",
                "contact_frames_worse_than_rigid"):
        assert t3["+E_silh"][key] == full[key], key
    init, cont = t3["Initialization"]["intersection_cm3"], t3["E_cont"]["intersection_cm3"]
    assert init > 0.1 and cont < init  # the squeeze presses the rigid template into the hand; E_cont resolves part


def test_pooled_rows_groups_progress_and_markdown(suite):
    res, _, calls = suite
    s = res.sessions[0]
    assert (s["doll"], s["form"]) == ("tiger", "squeeze") and not s.get("error")
    for t in ("1", "2", "3", "4"):
        assert set(next(iter(res.tables[t].values()))) == {"all", "doll=tiger", "form=squeeze"}
    _close(res.tables["3"]["+E_silh"]["all"]["miou"], s["tables"]["3"]["+E_silh"]["miou"])
    assert calls[-1] == ("done", 4, 4) and [d for _, d, _ in calls[:-1]] == [0, 1, 2, 3]
    md = res.markdown()
    for title in ("Table 1", "Table 2", "Table 3", "Table 4"):
        assert f"### {title} " in md
    assert "| paper (mean ± std) | 14.75 ± 6.81 | 10.66 ± 4.53 | 7.31 ± 3.64 |" in md
    row = next(line for line in md.splitlines() if line.startswith(f"| {s['name']} | ") and "→" in line)
    t3 = s["tables"]["3"]
    ratio = t3["+E_silh"]["contact_vertex_error_mm"] / t3["+E_silh"]["rigid_contact_vertex_error_mm"]
    assert f"| {ratio:.2f} |" in row  # the per-sequence row: deformed / rigid over the contact region
    json.dumps(res.to_dict())  # JSON-ready


def test_cli_suite_writes_json_and_markdown(case, capsys):
    rc = main(["evaluate", "--suite", str(case["seqs"]), "--tables", "1,4", "--views", "4,6",
               "--truth-root", str(case["session"].parent)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "### Table 1 " in out and "### Table 4 " in out and "### Table 3 " not in out
    doc = json.loads((case["seqs"] / "suite.json").read_text())
    assert set(doc["tables"]) == {"1", "4"} and doc["sessions"][0]["truth"] == str(case["session"])
    assert (case["seqs"] / "suite.md").read_text() == out


def test_a_sequence_that_cannot_be_read_is_a_row_with_its_reason(case, tmp_path):
    from hmdo_geom.suite import SuiteOptions, SuitePair, evaluate_suite

    res = evaluate_suite([SuitePair(seq=tmp_path / "gone", truth=case["session"])], SuiteOptions(tables=("2",)))
    assert "no sequence manifest" in res.sessions[0]["error"] and res.tables["2"] == {}
    assert "FAILED" in res.markdown()


def test_sequences_evaluated_in_worker_processes_give_the_same_records(case, tmp_path):
    from hmdo_geom.suite import SuiteOptions, SuitePair, evaluate_suite, find_pairs

    pairs = find_pairs(case["seqs"]) + [SuitePair(seq=tmp_path / "gone", truth=case["session"])]
    one = evaluate_suite(pairs, SuiteOptions(tables=("2",)))
    calls = []
    two = evaluate_suite(pairs, SuiteOptions(tables=("2",), workers=2), progress=lambda m, d, n: calls.append(d))
    def records(res):  # everything but the evaluation's own wall time
        return [{k: v for k, v in s.items() if k != "seconds"} for s in res.sessions]

    assert records(two) == records(one) and two.tables == one.tables
    assert sorted(calls)[-1] == 2 and "error" in two.sessions[1]
    with pytest.raises(ValueError, match="workers"):
        SuiteOptions(workers=0)


def test_cli_bad_input_gives_one_line(case, tmp_path, capsys):
    bad = [["evaluate", "--suite", str(tmp_path / "missing")],
           ["evaluate", "--suite", str(case["session"].parent)],  # sessions, not sequences
           ["evaluate"],
           ["evaluate", str(case["seq"]), "--suite", str(case["seqs"])],
           ["evaluate", "--suite", str(case["seqs"]), "--tables", "5"],
           ["evaluate", "--suite", str(case["seqs"]), "--tracking", "500x3U"],
           ["evaluate", "--suite", str(case["seqs"]), "--table3-rows", "Initialization,E_nope"],
           ["evaluate", "--suite", str(case["seqs"]), "--workers", "0"]]
    for argv in bad:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hmdo: error:"), (argv, err)


def test_pooling_weights_by_frames_and_pools_rms():
    from hmdo_geom.suite.report import pool_tables

    def sess(doll, n, mean, rms):
        return {"doll": doll, "form": "poke", "tables": {"1": {"4": {"n": n, "keypoint_error_mm": mean,
                                                                     "keypoint_rms_mm": rms}}}}

    t = pool_tables([sess("a", 1, 2.0, 3.0), sess("b", 3, 6.0, 7.0)], ("1",))["1"]["4"]
    assert t["all"]["n"] == 4 and t["all"]["keypoint_error_mm"] == pytest.approx(5.0)
    rms = np.sqrt((9.0 + 3 * 49.0) / 4)
    assert t["all"]["keypoint_std_mm"] == pytest.approx(np.sqrt(rms**2 - 25.0))
    assert t["doll=b"]["keypoint_error_mm"] == 6.0 and t["form=poke"]["sequences"] == 2


def test_spread_views():
    from hmdo_geom.suite import spread_views
    from hmdo_geom.synth.rig import make_rig

    rig = make_rig(seed=0)
    for n in (1, 4, 6, 10):
        v = spread_views(rig, n)
        assert v == sorted(set(v)) and len(v) == n and v[0] == 0
    assert spread_views(rig, 10) == list(range(10))
    with pytest.raises(ValueError, match="n: expected 1..10"):
        spread_views(rig, 11)
