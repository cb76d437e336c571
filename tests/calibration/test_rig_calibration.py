"""Synthetic rig calibration end to end: rendered ChArUco session → detection → intrinsics →
extrinsics → rig bundle adjustment, against the true rig; cut-off cameras; CLI exit codes."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from calibration.boards import Board
from calibration.bundle import BundleOptions, calibrate_rig
from calibration.detect import SessionDetections, detect_session
from calibration.diagnostics import (
    check_rig,
    compare_rigs,
    coverage_image,
    covisibility_report,
    metric_check,
    reprojection_report,
)
from calibration.extrinsics import init_extrinsics
from hmdo_geom.cli import main
from hmdo_geom.dataset import read_session
from hmdo_geom.rig import Rig, load_rig
from hmdo_geom.synth.board import BoardSessionOptions, write_board_session
from hmdo_geom.synth.rig import SynthRigOptions, make_rig
from hmdo_geom.transforms import rotvec_to_matrix

BOARD = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("calib") / "session"
    # three cameras 120° apart share views within calibrate_rig's 60° obliquity limit when they look down steeply
    rig = make_rig(SynthRigOptions(n_cameras=3, elevation_range_deg=(40.0, 60.0)), seed=0)
    opts = BoardSessionOptions(n_frames=14, scale=0.25, max_tilt_deg=30)
    write_board_session(root, rig, BOARD, options=opts, seed=0)
    dets = detect_session(read_session(root), BOARD)
    return root, load_rig(root / "truth" / "rig.json"), dets


def test_calibrates_synthetic_rig(synth):
    _, true, dets = synth
    cal = calibrate_rig(dets, BOARD)
    assert cal.ok, cal.reason
    cmp = compare_rigs(cal.rig, true)
    s = cmp.summary()
    # 3 cameras, 14 frames, 512×384 images (a quarter of the rig's resolution, f ≈ 580 px): the issue's
    # figures (0.02°, 0.5 mm, 0.1 %) are for 10 cameras × 100 full frames (benchmarks/calibration.py);
    # here a principal point known to ~2 px ties the rotations to ~0.2°
    assert s["max_rotation_deg"] < 0.5
    assert s["max_center_mm"] < 2.0
    assert s["max_abs_focal_pct"] < 0.5
    assert cal.bundle.rms_px < 0.3
    rep = reprojection_report(cal.bundle, dets.cameras)
    assert set(rep["per_camera"]) == set(dets.cameras) and all(v["rms_px"] < 0.3 for v in rep["per_camera"].values())
    m = metric_check(cal.bundle, BOARD)
    assert m["n_lengths"] > 5 and m["rms_error_mm"] < 0.5  # 0.2–0.4 m lengths triangulated to sub-mm
    again = calibrate_rig(dets, BOARD)
    for a, b in zip(cal.rig, again.rig, strict=True):  # deterministic
        assert np.array_equal(a.K, b.K) and np.array_equal(a.t, b.t)


def test_fixed_true_intrinsics_and_check(synth):
    _, true, dets = synth
    cal = calibrate_rig(dets, BOARD, initial=true, bundle_options=BundleOptions(refine_intrinsics=False))
    assert cal.ok
    for a, b in zip(cal.rig, true, strict=True):
        assert np.array_equal(a.K, b.K)
    s = compare_rigs(cal.rig, true).summary()
    assert s["max_rotation_deg"] < 0.1 and s["max_center_mm"] < 1.0
    res = check_rig(true, dets, BOARD)  # the true rig explains the views to detector noise
    assert res.rms_px < 0.15
    # a wrong rig does not: turn one camera by 0.5°
    cams = list(true.cameras)
    cams[1] = cams[1].with_pose(rotvec_to_matrix(np.array([0, 0.5 * np.pi / 180, 0])) @ cams[1].R, cams[1].t)

    worse = check_rig(Rig(cameras=tuple(cams)), dets, BOARD)
    assert worse.rms_px > 2 * res.rms_px


def _drop(dets: SessionDetections, keep) -> SessionDetections:
    return SessionDetections(cameras=list(dets.cameras), size_wh=dict(dets.size_wh),
                             views={c: {f: d for f, d in v.items() if keep(c, f)} for c, v in dets.views.items()})


def test_cut_off_camera_is_named(synth):
    _, true, dets = synth
    own = {f for f, d in dets.views["cam_02"].items() if d.ok}
    half = set(sorted(own)[: len(own) // 2])
    # cam_02 keeps its first half of frames, the others lose exactly those: no shared view with cam_02
    cut = _drop(dets, lambda c, f: (f in half) if c == "cam_02" else (f not in half))
    cal = calibrate_rig(cut, BOARD, initial=true)
    assert not cal.ok and "cam_02 never shares a board view with cam_00, cam_01" in cal.reason
    assert cal.extrinsics.disconnected == ["cam_02"]
    rep = covisibility_report(cal.extrinsics.covisibility, cut.cameras)
    assert not rep["connected"] and rep["components"][1] == ["cam_02"]
    blind = _drop(dets, lambda c, f: c != "cam_01")
    cal = calibrate_rig(blind, BOARD)
    assert not cal.ok and "cam_01" in cal.reason and "0 usable board views" in cal.reason


def test_init_extrinsics_chain_exact():
    """Noise-free poses: chaining recovers the relative poses exactly (camera 2 only via camera 1)."""
    rng = np.random.default_rng(0)
    cams = {n: (rotvec_to_matrix(rng.normal(0, 0.3, 3)), rng.normal(0, 0.5, 3)) for n in ("a", "b", "c")}
    boards = {k: (rotvec_to_matrix(rng.normal(0, 0.3, 3)), rng.normal(0, 0.2, 3) + [0, 0, 1]) for k in range(6)}
    seen = {"a": [0, 1, 2], "b": [2, 3, 4], "c": [4, 5]}
    poses = {n: {k: (cams[n][0] @ boards[k][0], cams[n][0] @ boards[k][1] + cams[n][1]) for k in seen[n]}
             for n in cams}
    res = init_extrinsics(poses, ["a", "b", "c"], root="a")
    assert res.ok and [e[:2] for e in res.tree] == [("a", "b"), ("b", "c")]
    Ra, ta = cams["a"]
    for n in ("b", "c"):
        R, t = res.cam_from_rig[n]
        Rn, tn = cams[n]
        assert np.allclose(R, Rn @ Ra.T, atol=1e-12) and np.allclose(t, tn - Rn @ Ra.T @ ta, atol=1e-12)


def test_coverage_image(synth):
    _, true, dets = synth
    img = coverage_image(dets.usable("cam_00"), dets.size_wh["cam_00"])
    assert img.shape == (384, 512, 3) and img.dtype == np.uint8 and (img[:, :, 1] > 100).any()


def _err_lines(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("hmdo: error")]


def test_cli_calibrate_and_errors(synth, tmp_path, capsys):
    root, true, _ = synth
    out = tmp_path / "calib" / "rig.json"
    assert main(["calib", "charuco", str(root), "--board", str(root / "board.json"), "--out", str(out),
                 "--easymocap", str(tmp_path / "em"), "--colmap", str(tmp_path / "colmap")]) == 0
    rig = load_rig(out)
    assert rig.names == true.names and (out.parent / "rig_report.json").is_file()
    assert (out.parent / "coverage" / "cam_02.png").is_file() and (tmp_path / "em" / "extri.yml").is_file()
    assert main(["calib", "check", str(out), str(root)]) == 0
    assert main(["calib", "convert", str(tmp_path / "colmap"), "--to", "rig", "--out", str(tmp_path / "r.json")]) == 0
    capsys.readouterr()
    # empty session
    (tmp_path / "empty").mkdir()
    assert main(["calib", "charuco", str(tmp_path / "empty"), "--board", str(root / "board.json"),
                 "--out", str(tmp_path / "x.json")]) == 2
    assert len(_err_lines(capsys)) == 1
    # wrong board: a 9×7 chessboard definition on a ChArUco session
    from calibration.boards import save_board

    save_board(tmp_path / "wrong.json", Board(type="chessboard", squares_xy=(9, 7), square_size=0.05, marker_size=0))
    assert main(["calib", "charuco", str(root), "--board", str(tmp_path / "wrong.json"),
                 "--out", str(tmp_path / "x.json")]) == 2
    (line,) = _err_lines(capsys)
    assert "found in none" in line
    # an unreadable image
    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    (bad / "cams" / "cam_01" / "000003.png").write_bytes(b"not a png")
    assert main(["calib", "charuco", str(bad), "--board", str(root / "board.json"),
                 "--out", str(tmp_path / "x.json")]) == 2
    (line,) = _err_lines(capsys)
    assert "000003.png" in line


def test_scale_from_board_recovers_metric_scale(synth):
    from calibration.sfm import scale_from_board

    _, true, dets = synth
    half = Rig(cameras=tuple(c.with_pose(c.R, 0.5 * c.t) for c in true))  # the rig at half scale
    assert scale_from_board(half, dets, BOARD) == pytest.approx(2.0, rel=2e-3)


def test_repeatability_reports_spread(synth):
    from calibration.diagnostics import repeatability

    _, _, dets = synth
    rep = repeatability(dets, BOARD, n_resamples=3, fraction=0.8, seed=1)
    assert rep["n_ok"] == 3
    for c in dets.cameras:  # subsets differ, so parameters spread a little, but stay within a few px / mm
        assert 0 < rep[c]["fx_std_px"] < 5 and 0 <= rep[c]["center_std_mm"] < 5
    # centres are in the root camera's frame (the root itself sits at 0); the others move
    assert max(rep[c]["center_std_mm"] for c in dets.cameras) > 0


def test_compare_rigs_is_gauge_free():
    """A rig moved by any rigid world transform compares as exact; one camera turned by 0.05° shows that
    turn (the gauge-free rotation spreads only 1/C of it onto the others)."""
    true = make_rig(SynthRigOptions(n_cameras=6), seed=1)
    G, g = rotvec_to_matrix(np.array([0.3, -0.2, 1.0])), np.array([0.5, -1.0, 0.2])  # new_world_from_world
    moved = [c.with_pose(c.R @ G.T, c.t - c.R @ G.T @ g) for c in true]
    s = compare_rigs(Rig(cameras=tuple(moved)), true)
    assert s.rotation_deg.max() < 1e-9 and s.rotation_gauge_free_deg.max() < 1e-9 and s.center_mm.max() < 1e-9
    turn = rotvec_to_matrix(np.deg2rad(0.05) * np.array([0.0, 1.0, 0.0]))
    moved[2] = moved[2].with_pose(turn @ moved[2].R, turn @ moved[2].t)  # about its own centre
    s = compare_rigs(Rig(cameras=tuple(moved)), true)
    assert abs(s.rotation_gauge_free_deg[2] - 0.05 * 5 / 6) < 2e-3
    assert s.center_mm.max() < 0.05  # the rigid fit uses the axes too: a turn leaks a little into centres
    assert np.all(np.delete(s.rotation_gauge_free_deg, 2) < 0.05 / 6 + 2e-3)


def test_cli_also_session_bundle_adjusts_both_takes(synth, tmp_path, capsys):
    """A second take of the same rig (board tilted more) joins the first in one bundle adjustment; a take of
    another rig is refused in one line."""
    import json

    root, true, _ = synth
    rig = make_rig(SynthRigOptions(n_cameras=3, elevation_range_deg=(40.0, 60.0)), seed=0)
    take2 = tmp_path / "take2"
    write_board_session(take2, rig, BOARD, options=BoardSessionOptions(n_frames=6, scale=0.25, max_tilt_deg=45),
                        seed=1)
    out = tmp_path / "calib" / "rig.json"
    assert main(["calib", "charuco", str(root), "--board", str(root / "board.json"), "--out", str(out),
                 "--also-session", str(take2)]) == 0
    images = json.loads((out.parent / "rig_report.json").read_text())["images"]
    frames = {r["frame"] for r in images}
    assert len(images) == 3 * (14 + 6) and frames == set(range(20))  # take 2's frames follow take 1's
    s = compare_rigs(load_rig(out), true).summary()
    assert s["max_rotation_deg"] < 0.5 and s["max_center_mm"] < 2.0  # the single-take bounds still hold
    other = tmp_path / "other"
    write_board_session(other, make_rig(SynthRigOptions(n_cameras=2), seed=3), BOARD,
                        options=BoardSessionOptions(n_frames=3, scale=0.25), seed=2)
    capsys.readouterr()
    assert main(["calib", "charuco", str(root), "--board", str(root / "board.json"), "--out", str(tmp_path / "x.json"),
                 "--also-session", str(other)]) == 2
    (line,) = _err_lines(capsys)
    assert "--also-session" in line and "cameras" in line
