"""Two-sided ChArUco boards: back-face geometry, board.json fields, detection of the mirrored back print
against the renderer's truth, printing both faces, and a ring of cameras of which some see only the back."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.boards import Board, BoardFace, board_from_dict, load_board, printable_board, save_board
from calibration.detect import detect_board
from calibration.intrinsics import board_from_face_plane_pose, board_pose_pnp, face_plane_points
from hmdo_geom.camera import Camera
from hmdo_geom.synth.board import BoardRenderer, BoardSessionOptions, upright_pose
from hmdo_geom.transforms import look_at

BOARD = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035, two_sided=True, thickness=0.004)


def test_back_corners_lie_behind_the_front_ones():
    n = BOARD.n_corners
    P = BOARD.corner_points()
    assert BOARD.n_corner_ids == 2 * n and P.shape == (2 * n, 3)
    front, back = P[:n], P[n:]
    assert np.allclose(front, Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035).corner_points())
    assert np.allclose(front, BOARD.cv_board().getChessboardCorners(), atol=1e-7)
    assert np.allclose(back[:, :2], front[:, :2]) and np.allclose(back[:, 2], 0.004)  # behind, z into the board
    # in the back page as printed (np.fliplr of the front), corner k sits at the mirrored x, width − x_k
    tex_f, mpx = BOARD.texture(px_per_square=40)
    tex_b, _ = BOARD.texture(px_per_square=40, face="back")
    assert np.array_equal(tex_b, tex_f[:, ::-1])
    assert list(BOARD.face_ids([0, 5], BoardFace.BACK)) == [n, n + 5]
    assert list(BOARD.front_ids([n + 3, 3])) == [3, 3] and list(BOARD.face_of([n, n - 1])) == [True, False]
    # each face's edges and diagonal are known lengths
    assert len(BOARD.known_lengths()) == 6 and all(a >= n and b >= n for a, b, _ in BOARD.known_lengths()[3:])


def test_face_plane_pose_round_trip():
    ids = np.arange(BOARD.n_corners, 2 * BOARD.n_corners)
    local, z = face_plane_points(BOARD, ids)
    assert z == pytest.approx(0.004) and np.allclose(local[:, 2], 0)
    R, t = look_at(np.array([0.1, 0.2, 0.8]), np.array([0.15, 0.1, 0.0]), up=np.array([0.0, -1.0, 0.0]))
    t_plane = t + z * R[:, 2]  # cam_from_plane of the plane z = thickness
    Rb, tb = board_from_face_plane_pose(R, t_plane, z)
    assert np.allclose(local @ R.T + t_plane, BOARD.corner_points()[ids] @ Rb.T + tb)
    with pytest.raises(ValueError, match="one board face"):
        face_plane_points(BOARD, np.array([0, BOARD.n_corners]))


def test_board_json_two_sided_fields(tmp_path):
    old = {"type": "charuco", "squares_xy": [7, 5], "square_size": 0.05, "marker_size": 0.035,
           "dictionary": "DICT_4X4_50"}
    b = board_from_dict(old)
    assert not b.two_sided and b.n_corner_ids == b.n_corners and "two_sided" not in b.to_dict()
    save_board(tmp_path / "b.json", BOARD)
    d = json.loads((tmp_path / "b.json").read_text())
    assert d["two_sided"] is True and d["thickness"] == 0.004
    assert load_board(tmp_path / "b.json") == BOARD
    assert board_from_dict({**old, "two_sided": True}).thickness == pytest.approx(0.003)  # the default
    bad = [({"two_sided": "yes"}, "two_sided: expected true or false"),
           ({"two_sided": True, "thickness": -0.001}, "thickness: expected a length in metres"),
           ({"two_sided": True, "thickness": "3mm"}, "thickness: expected a length in metres"),
           ({"thickness": 0.003}, "thickness: only for a two-sided board"),
           ({"type": "chessboard", "two_sided": True}, "two_sided: expected a ChArUco board")]
    for extra, msg in bad:
        p = tmp_path / "bad.json"
        p.write_text(json.dumps({**old, **extra}))
        with pytest.raises(ValueError, match=msg) as exc:
            load_board(p)
        assert str(p) in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(ValueError, match="not two-sided"):
        Board().texture(face="back")


def _render(board: Board, cam: Camera, world_from_board, seed: int = 0) -> np.ndarray:
    o = BoardSessionOptions(supersample=3, px_per_square=96, blur_sigma_px=(0.5, 0.5), noise_dn=1.0,
                            gain_range=(0.9, 1.0))
    return BoardRenderer(cam, board, o, seed=seed).render(world_from_board, np.random.default_rng(seed))


def _camera(eye, target) -> Camera:
    R, t = look_at(np.asarray(eye, float), np.asarray(target, float))
    return Camera(name="c", size_wh=(640, 480), K=[[700, 0, 319.5], [0, 700, 239.5], [0, 0, 1]], R=R, t=t)


def test_mirrored_back_face_detected_at_its_true_pixels():
    """A camera behind an upright board: the back print is decoded in the mirror image, mapped back to
    the image's pixels and given back ids whose 3D points project onto the detections (renderer truth)."""
    R = upright_pose(0.2)  # front faces about world −y
    centre = np.array([0.0, 0.0, 0.3])
    t = centre - R @ np.array([*np.multiply(BOARD.size_m, 0.5), 0.0])
    behind = _camera(centre + [0.15, 0.75, 0.2], centre)  # +y side: the back
    img = _render(BOARD, behind, (R, t))
    det = detect_board(img, BOARD)
    assert det.ok and det.face is BoardFace.BACK and len(det.ids) == BOARD.n_corners
    assert np.all(det.ids >= BOARD.n_corners)
    uv, _ = behind.project(BOARD.corner_points()[det.ids] @ R.T + t)
    err = np.linalg.norm(det.corners - uv, axis=1)
    assert np.median(err) < 0.1 and err.max() < 0.35
    # the alternatives are far off: the front face's points (4 mm nearer) and mirrored x on the back
    front_uv, _ = behind.project(BOARD.corner_points()[BOARD.front_ids(det.ids)] @ R.T + t)
    assert np.median(np.linalg.norm(det.corners - front_uv, axis=1)) > 1.0
    mirrored = BOARD.corner_points()[det.ids] * [-1, 1, 1] + [BOARD.size_m[0], 0, 0]
    assert np.median(np.linalg.norm(det.corners - behind.project(mirrored @ R.T + t)[0], axis=1)) > 10
    # a one-sided board definition finds nothing there (OpenCV reads no mirrored marker)
    one = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)
    assert not detect_board(img, one).ok
    # PnP of the back view recovers the board pose in the one board frame
    cam0 = behind.with_pose(np.eye(3), np.zeros(3))
    Rp, tp = board_pose_pnp(cam0, BOARD, det)
    assert np.allclose(Rp, behind.R @ R, atol=2e-3) and np.allclose(tp, behind.R @ t + behind.t, atol=1e-3)
    # the same board from the front is the front face
    front = _camera(centre + [-0.1, -0.75, 0.2], centre)
    det_f = detect_board(_render(BOARD, front, (R, t), seed=1), BOARD)
    assert det_f.ok and det_f.face is BoardFace.FRONT and np.all(det_f.ids < BOARD.n_corners)
    uv, _ = front.project(BOARD.corner_points()[det_f.ids] @ R.T + t)
    assert np.median(np.linalg.norm(det_f.corners - uv, axis=1)) < 0.1


def test_view_showing_both_faces_keeps_the_larger():
    """Both prints in one image (a whole board beside a mirrored, partly hidden one): the face with more
    corners wins, whichever it is."""
    R = upright_pose(0.0)
    centre = np.array([0.0, 0.0, 0.3])
    t = centre - R @ np.array([*np.multiply(BOARD.size_m, 0.5), 0.0])
    img = _render(BOARD, _camera(centre + [0.0, -0.8, 0.0], centre), (R, t))
    part = img.copy()
    # the top half hidden. (Hiding the left half instead leaves a mirrored marker that OpenCV decodes as a
    # second id 9 — some DICT_4X4_50 codes read as other ids when mirrored — and a duplicated id makes
    # CharucoDetector return no corner at all: an artefact of pasting both prints into one image.)
    part[: img.shape[0] // 2] = 128
    n = BOARD.n_corners
    for left, right, face in ((img, part[:, ::-1], BoardFace.FRONT), (part, img[:, ::-1], BoardFace.BACK)):
        det = detect_board(np.hstack([left, right]), BOARD)
        assert det.ok and det.face is face and len(det.ids) == n
        assert np.all((det.ids >= n) == (face is BoardFace.BACK))


def test_printable_back_page(tmp_path):
    from hmdo_geom.cli import main

    front = printable_board(BOARD, dpi=60)
    back = printable_board(BOARD, dpi=60, face="back")
    assert front.shape == back.shape
    assert main(["calib", "board", "--two-sided", "--thickness-m", "0.004", "--dpi", "60", "--out",
                 str(tmp_path / "board.png"), "--board-json", str(tmp_path / "board.json")]) == 0
    assert (tmp_path / "board.png").is_file() and (tmp_path / "board_back.png").is_file()
    b = load_board(tmp_path / "board.json")
    assert b.two_sided and b.thickness == 0.004


@pytest.fixture(scope="module")
def ring(tmp_path_factory):
    """6 cameras around the table, a two-sided board held upright, its front towards world −y ± 60°:
    the cameras on the +y side see only its back (about 45 s: rendering dominates)."""
    from calibration.detect import detect_session
    from hmdo_geom.dataset import read_session
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.board import write_board_session
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    root = tmp_path_factory.mktemp("ring") / "session"
    rig = make_rig(SynthRigOptions(n_cameras=6, elevation_range_deg=(15.0, 35.0)), seed=0)
    opts = BoardSessionOptions(n_frames=18, scale=0.25, upright=True, max_yaw_deg=60, max_tilt_deg=35,
                               center_spread=0.1)
    res = write_board_session(root, rig, BOARD, options=opts, seed=0, workers=2)
    return root, load_rig(root / "truth" / "rig.json"), detect_session(read_session(root), BOARD), res


def test_ring_with_back_only_cameras_calibrates(ring):
    from calibration.bundle import BundleOptions, calibrate_rig
    from calibration.diagnostics import compare_rigs, metric_check

    root, true, dets, res = ring
    back_only = [c for c in dets.cameras if dets.usable(c) and all(d.face is BoardFace.BACK for d in dets.usable(c))]
    front_only = [c for c in dets.cameras if dets.usable(c) and all(d.face is BoardFace.FRONT for d in dets.usable(c))]
    assert back_only and front_only, (back_only, front_only)
    for c in dets.cameras:  # a camera finds the back face exactly where it stands behind the board
        behind = set(res["visible_back"].get(c, []))
        assert all((d.frame in behind) == (d.face is BoardFace.BACK) for d in dets.usable(c))
    cal = calibrate_rig(dets, BOARD)
    assert cal.ok, cal.reason
    s = compare_rigs(cal.rig, true).summary()
    # 18 frames at 512×384 (f ≈ 580 px), as the 3-camera test of test_rig_calibration.py; measured
    # 0.32°, 1.04 mm, 0.15 % (the 10-camera ring of benchmarks/calibration.py --two-sided is the real figure)
    assert s["max_rotation_deg"] < 0.6 and s["max_center_mm"] < 2.0 and s["max_abs_focal_pct"] < 0.5
    assert cal.bundle.rms_px < 0.3
    assert metric_check(cal.bundle, BOARD)["rms_error_mm"] < 0.5
    # the extrinsics alone (true intrinsics fixed): measured 0.028°, 0.37 mm
    fixed = calibrate_rig(dets, BOARD, initial=true, bundle_options=BundleOptions(refine_intrinsics=False))
    s = compare_rigs(fixed.rig, true).summary()
    assert fixed.ok and s["max_rotation_deg"] < 0.1 and s["max_center_mm"] < 1.0


def test_ring_both_bundle_adjusters_use_back_points(ring):
    """pycolmap's and the scipy bundle adjustment both read the back face's 3D points: with the true rig and
    board poses held (only board poses refined) each explains the back views to detector noise — a wrong
    z or a mirrored x would cost pixels."""
    from calibration.bundle import BundleBackend, BundleOptions, adjust_rig, observations_from_detections
    from hmdo_geom.synth.board import read_board_truth
    from hmdo_geom.transforms import compose, invert

    root, true, dets, _ = ring
    ref = true.names[0]
    world_from_ref = invert(true[ref].R, true[ref].t)
    cam_from_rig = {c.name: compose((c.R, c.t), world_from_ref) for c in true}
    rig_from_board = {k: compose((true[ref].R, true[ref].t), p) for k, p in enumerate(read_board_truth(root))}
    obs = observations_from_detections(dets, true.names)
    back = BOARD.face_of(obs.point)
    assert back.sum() > 300 and (~back).sum() > 300
    for backend in BundleBackend:
        ba = adjust_rig(list(true), cam_from_rig, rig_from_board, obs, BOARD, root=ref,
                        options=BundleOptions(backend=backend, refine_intrinsics=False, fix_extrinsics=True))
        assert ba.success, ba.message
        e = np.linalg.norm(ba.residuals_px, axis=1)
        assert np.median(e[back]) < 0.1 and np.median(e[~back]) < 0.1, backend
        assert np.sqrt(np.mean(e[back & ba.inlier] ** 2)) < 0.25, backend


def test_ring_read_as_one_sided_is_cut_off(ring):
    from calibration.bundle import calibrate_rig
    from calibration.detect import detect_session
    from hmdo_geom.dataset import read_session

    root, true, dets, _ = ring
    one = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)
    back_only = [c for c in dets.cameras if dets.usable(c) and all(d.face is BoardFace.BACK for d in dets.usable(c))]
    cal = calibrate_rig(detect_session(read_session(root), one, cameras=[true.names[-1]] + back_only[:1]), one,
                        initial=true)
    assert not cal.ok and f"{back_only[0]} never sees the board" in cal.reason and "two_sided" in cal.reason
