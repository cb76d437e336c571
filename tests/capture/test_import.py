"""``hmdo capture import``: sessions from other tools' videos / image folders, aligned by timestamps or offsets,
dropped frames marked missing (never shifted), rotations, resume, bad input, and an imported board session
that calibrates."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from hmdo_geom.capture.importer import ImportOptions, Transfer, import_session
from hmdo_geom.cli import main
from hmdo_geom.dataset import read_session
from hmdo_geom.fileio import read_json

W, H, FPS = 64, 48, 30.0
STEREO = Path(__file__).resolve().parents[3] / "shared" / "data" / "calib" / "opencv_stereo"


def pattern(k: int) -> np.ndarray:
    """(H, W, 3) uint8 BGR frame encoding ``k`` in 8 bit columns (rows 16..47) under a top-left marker."""
    img = np.zeros((H, W, 3), np.uint8)
    img[:16, :16] = (0, 255, 0)
    for b in range(8):
        if k >> b & 1:
            img[16:, b * 8:(b + 1) * 8] = 255
    return img


def decode(rgb: np.ndarray) -> int:
    """The index :func:`pattern` encoded (``rgb`` as Session.image returns it)."""
    return sum(1 << b for b in range(8) if rgb[20:, b * 8 + 2:(b + 1) * 8 - 2].mean() > 128)


def write_video(path: Path, values: list[int], fourcc: str = "mp4v") -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), FPS, (W, H))
    assert w.isOpened()
    for k in values:
        w.write(pattern(k))
    w.release()
    return path


# grid frames each camera recorded: port_2 starts 2 frames late and drops frame 5
RECORDED = {0: list(range(10)), 1: list(range(10)), 2: [2, 3, 4, 6, 7, 8, 9], 3: list(range(10))}


@pytest.fixture
def caliscope(tmp_path) -> Path:
    """A caliscope-style recording: port_N.mp4 + frame_time_history.csv (sync_index,port,frame_index,frame_time)."""
    src = tmp_path / "recording"
    src.mkdir()
    rng = np.random.default_rng(0)
    rows = []
    for port, grid in RECORDED.items():
        write_video(src / f"port_{port}.mp4", grid)
        for i, g in enumerate(grid):  # frame_index: a camera-internal counter, not the video position
            rows.append((g, port, 100 * port + i + 7, 5000.0 + g / FPS + 0.4e-3 * port + rng.normal(0, 0.5e-3)))
    rows.sort(key=lambda r: r[3])
    with open(src / "frame_time_history.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sync_index", "port", "frame_index", "frame_time"])
        w.writerows(rows)
    return src


def _errors(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("hmdo: error")]


def test_caliscope_videos_aligned_by_timestamps(caliscope, tmp_path):
    out = tmp_path / "session"
    assert main(["-q", "capture", "import", str(caliscope), "--out", str(out)]) == 0
    ses = read_session(out)
    names = [f"port_{p}" for p in RECORDED]
    assert ses.camera_names == names and ses.n_frames == 10
    assert ses.manifest.fps == pytest.approx(FPS, rel=1e-3)
    assert ses.missing == {"port_2": [0, 1, 5]}
    assert ses.manifest.extra["missing_frames"] == {"port_2": [0, 1, 5]}
    assert not ses.layout.image("port_2", 5).exists() and ses.layout.image("port_2", 6).is_file()
    for port, grid in RECORDED.items():
        for g in grid:  # every frame sits at its own grid index: the drop shifted nothing
            assert decode(ses.image(f"port_{port}", g)) == g
    with pytest.raises(ValueError, match="missing"):
        ses.image("port_2", 5)
    imp = read_json(out / "manifest.json")["import"]
    assert imp["method"] == "timestamps" and imp["cameras"]["port_2"]["offset_frames"] == 2
    assert [imp["cameras"][n]["offset_frames"] for n in ("port_0", "port_1", "port_3")] == [0, 0, 0]
    assert imp["cameras"]["port_2"]["missing"] == [0, 1, 5] and imp["cameras"]["port_1"]["residual_max_ms"] < 3
    ts = ses.timestamps()
    assert len(ts) == 37 and (5, "port_2") not in ts and ts[(9, "port_0")] == pytest.approx(9 / FPS, abs=3e-3)
    prov = read_json(out / "manifest.json")["provenance"]
    assert prov["tool"] == "hmdo capture import" and str(caliscope / "frame_time_history.csv") in prov["inputs"]


def test_offsets_and_copy(tmp_path):
    """No timestamps: --frame-offsets; --transfer copy keeps a video whose frames need no re-timing."""
    src = tmp_path / "src"
    src.mkdir()
    write_video(src / "cam_a.avi", list(range(10)), "MJPG")
    write_video(src / "cam_b.avi", list(range(2, 10)), "MJPG")
    out = tmp_path / "s"
    opts = ImportOptions(fps=FPS, frame_offsets={"cam_b": 2}, transfer=Transfer.COPY)
    res = import_session(src, out, opts)
    ses = read_session(out)
    assert res.alignment.method == "offsets" and ses.missing == {"cam_b": [0, 1]}
    assert ses.videos == {"cam_a": out / "cams" / "cam_a.avi"} and (out / "cams" / "cam_b").is_dir()
    assert [decode(ses.image("cam_a", k)) for k in range(10)] == list(range(10))
    assert [decode(ses.image("cam_b", k)) for k in range(2, 10)] == list(range(2, 10))
    m = read_json(out / "manifest.json")
    assert m["import"]["cameras"]["cam_a"]["storage"] == "video-copy" and m["import"]["timestamps_kind"] == "nominal"


def test_image_folders_numbers_our_csv_rotation_and_frames(tmp_path):
    """Image folders named by frame number (sizes differ per camera), our own CSV, --rotate-deg, --frames."""
    src = tmp_path / "src"
    for cam, nums in (("cam0", [123, 124, 125, 126, 127]), ("cam1", [123, 124, 126, 127])):
        (src / cam).mkdir(parents=True)
        for n in nums:
            img = pattern(n - 123)
            if cam == "cam1":
                img = cv2.resize(img, (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST)
            cv2.imwrite(str(src / cam / f"{n:06d}.png"), img)
    with open(src / "timestamps.csv", "w") as f:
        f.write("frame,camera,timestamp_s\n")
        f.writelines(f"{n},{cam},{12.0 + (n - 123) / FPS + 1e-3 * (cam == 'cam1'):.6f}\n"
                     for cam, nums in (("cam0", [123, 124, 125, 126, 127]), ("cam1", [123, 124, 126, 127]))
                     for n in nums)
    out = tmp_path / "s"
    assert main(["-q", "capture", "import", str(src), "--out", str(out), "--rotate-deg", "cam0=90",
                 "--frames", "1:"]) == 0
    ses = read_session(out)
    assert ses.n_frames == 4 and ses.missing == {"cam1": [1]}
    img = ses.image("cam0", 0)
    assert img.shape == (W, H, 3)  # rotated 90° clockwise: 48 wide, 64 tall
    def green(block):
        return block[..., 1].mean() > 200 and block[..., 0].mean() < 50

    assert green(img[:16, -16:]) and not green(img[:16, :16])  # the top-left marker went top-right
    assert decode(cv2.rotate(img[:, :, ::-1], cv2.ROTATE_90_COUNTERCLOCKWISE)[:, :, ::-1]) == 1
    assert [decode(cv2.resize(ses.image("cam1", k), (W, H), interpolation=cv2.INTER_NEAREST)) for k in (0, 2, 3)] \
        == [1, 3, 4]
    m = read_json(out / "manifest.json")
    assert m["cameras"][0]["size_wh"] == [H, W] and m["cameras"][1]["size_wh"] == [2 * W, 2 * H]
    assert m["import"]["cameras"]["cam0"]["rotation_from"] == "flag"


def test_rerun_resumes_or_refuses(caliscope, tmp_path, capsys):
    out = tmp_path / "s"

    def stop_after_5(done, total):
        if done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        import_session(caliscope, out, progress=stop_after_5)
    assert not (out / "manifest.json").exists() and (out / ".import_plan.json").is_file()
    res = import_session(caliscope, out)
    assert res.skipped == 5 and res.written == 32 and not (out / ".import_plan.json").exists()
    again = import_session(caliscope, out)
    assert again.already_complete and again.written == 0
    assert main(["-q", "capture", "import", str(caliscope), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["-q", "capture", "import", str(caliscope), "--out", str(out), "--frames", "0:5"]) == 2
    (line,) = _errors(capsys)
    assert "already holds a session" in line


def _bad_csv(src: Path, text: str) -> Path:
    (src / "frame_time_history.csv").write_text(text)
    return src


@pytest.mark.parametrize("case, expect", [
    ("empty", "nothing to import"),
    ("unreadable video", "port_1.mp4"),
    ("corrupt image", "000002.png"),
    ("duplicate names", "given twice"),
    ("missing column", "columns"),
    ("non-numeric", "line 3: frame_time"),
    ("rate mismatch", "camera port_1: cannot align"),
    ("no overlap", "do not overlap"),
    ("bad offset", "--frame-offsets"),
    ("bad rotation", "--rotate-deg"),
])
def test_bad_input_exit_2_one_line(case, expect, caliscope, tmp_path, capsys):
    src, extra = caliscope, []
    if case == "empty":
        src = tmp_path / "empty"
        src.mkdir()
    elif case == "unreadable video":
        (src / "port_1.mp4").write_bytes(b"\x00not a video" * 50)
    elif case == "corrupt image":
        src = tmp_path / "imgs"
        for cam in ("a", "b"):
            (src / cam).mkdir(parents=True)
            for k in range(3):
                cv2.imwrite(str(src / cam / f"{k:06d}.png"), pattern(k))
        (src / "b" / "000002.png").write_bytes(b"\x89PNG broken")
        extra = ["--fps", "30"]
    elif case == "duplicate names":
        write_video(src / "port_1.avi", [0, 1], "MJPG")
    elif case == "missing column":
        _bad_csv(src, "sync_index,port,frame_index\n0,0,0\n")
    elif case == "non-numeric":
        _bad_csv(src, "sync_index,port,frame_index,frame_time\n0,0,0,1.0\n1,0,1,abc\n")
    elif case in ("rate mismatch", "no overlap"):
        lines = ["sync_index,port,frame_index,frame_time"]
        for port, grid in RECORDED.items():
            for i, g in enumerate(grid):
                t = 10 + g / FPS
                if port == 1:
                    t = 10 + g / 25.0 if case == "rate mismatch" else 99 + g / FPS
                lines.append(f"{g},{port},{i},{t:.6f}")
        _bad_csv(src, "\n".join(lines) + "\n")
    elif case == "bad offset":
        extra = ["--frame-offsets", "port_9=2"]
    elif case == "bad rotation":
        extra = ["--rotate-deg", "port_1=45"]
    assert main(["-q", "capture", "import", str(src), "--out", str(tmp_path / "out"), *extra]) == 2
    (line,) = _errors(capsys)
    assert expect in line
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_imported_board_recording_calibrates(tmp_path):
    """A rendered ChArUco session laid out as caliscope would (port_N.avi + frame_time_history.csv, no manifest;
    port_3 dropped frame 4), imported, then `hmdo calib charuco`: the rig matches the truth as closely as the
    calibration of the rendered session itself (0.59°, 1.2 mm with these 10 frames at 410×307)."""
    from calibration.boards import Board
    from calibration.diagnostics import compare_rigs
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.board import BoardSessionOptions, write_board_session
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    board = Board(squares_xy=(7, 5), square_size=0.05, marker_size=0.035)
    rendered = tmp_path / "rendered"  # what `hmdo synth board` writes; elevations as tests/calibration use
    rig = make_rig(SynthRigOptions(n_cameras=4, elevation_range_deg=(40.0, 60.0)), seed=0)
    write_board_session(rendered, rig, board, options=BoardSessionOptions(n_frames=10, scale=0.2, max_tilt_deg=30,
                                                                          supersample=1), seed=0)
    ses = read_session(rendered)
    rec = tmp_path / "recording"
    rec.mkdir()
    rows = []
    for port, cam in enumerate(ses.camera_names):
        kept = [k for k in range(ses.n_frames) if not (port == 3 and k == 4)]
        size = ses.image(cam, 0).shape[1::-1]
        w = cv2.VideoWriter(str(rec / f"port_{port}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 2.0, size)
        w.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
        for i, k in enumerate(kept):
            w.write(np.ascontiguousarray(ses.image(cam, k)[:, :, ::-1]))
            rows.append((k, port, i, 100.0 + k / 2.0 + 1e-3 * port))
        w.release()
    with open(rec / "frame_time_history.csv", "w", newline="") as f:
        csv.writer(f).writerows([("sync_index", "port", "frame_index", "frame_time"), *rows])
    imported = tmp_path / "imported"
    assert main(["-q", "capture", "import", str(rec), "--out", str(imported),
                 "--names", ",".join(ses.camera_names)]) == 0
    assert read_session(imported).missing == {"cam_03": [4]}
    out = tmp_path / "calib" / "rig.json"
    assert main(["-q", "calib", "charuco", str(imported), "--board", str(rendered / "board.json"),
                 "--out", str(out), "--threads", "2"]) == 0
    s = compare_rigs(load_rig(out), load_rig(rendered / "truth" / "rig.json")).summary()
    assert s["max_rotation_deg"] < 1.5 and s["max_center_mm"] < 4.0 and s["max_abs_focal_pct"] < 1.5


@pytest.mark.skipif(not STEREO.is_dir(), reason=f"{STEREO} not present")
def test_opencv_stereo_pictures(tmp_path):
    """OpenCV's left01.jpg … right14.jpg (no 10): one flat folder → two cameras, frame 9 missing in both; the
    chessboard (9×6 inner corners) gives each camera's intrinsics near the sample's reference."""
    from calibration.boards import Board, save_board
    from hmdo_geom.rig import load_rig

    out = tmp_path / "stereo"
    assert main(["-q", "capture", "import", str(STEREO), "--out", str(out), "--fps", "1", "--transfer", "copy"]) == 0
    ses = read_session(out)
    assert ses.camera_names == ["left", "right"] and ses.n_frames == 14
    assert ses.missing == {"left": [9], "right": [9]} and ses.image("right", 13).shape == (480, 640, 3)
    assert ses.frames["left"][0].suffix == ".jpg"
    save_board(tmp_path / "board.json", Board(type="chessboard", squares_xy=(10, 7), square_size=0.025,
                                              marker_size=0.0))
    assert main(["-q", "calib", "intrinsics", str(out), "--board", str(tmp_path / "board.json"),
                 "--out", str(tmp_path / "rig.json")]) == 0
    ref = cv2.FileStorage(str(STEREO / "reference_intrinsic.yml"), cv2.FILE_STORAGE_READ)
    for cam, key in zip(load_rig(tmp_path / "rig.json"), ("M1", "M2"), strict=True):
        K = ref.getNode(key).mat()
        assert abs(cam.K[0, 0] / K[0, 0] - 1) < 0.03 and np.abs(cam.K[:2, 2] - K[:2, 2]).max() < 20


def test_align_by_timestamps_nearest_slot_and_reference_phase():
    """A camera 10 ms behind the reference keeps its frame numbers; two frames on one slot keep the nearer."""
    from hmdo_geom.capture.sync import align_by_timestamps

    p = 1 / FPS
    t_ref = 3.0 + p * np.arange(6)
    late = 3.010 + p * np.array([0, 1, 1.1, 2, 4, 5])  # its third frame: a stray 0.1 period after frame 1
    al = align_by_timestamps({"a": t_ref, "b": late}, fps=FPS, reference="a", max_rate_mismatch_frac=0.5)
    assert al.n_frames == 6 and al.missing("b") == [3]
    assert al.sources["b"] == {0: 0, 1: 1, 2: 3, 4: 4, 5: 5} and al.unassigned == {"b": [2]}
    assert al.residual_max_s["b"] == pytest.approx(0.010, abs=1e-9) and al.offset_frames("b") == 0


def test_link_transfer(tmp_path):
    src = tmp_path / "src"
    for cam in ("a", "b"):
        (src / cam).mkdir(parents=True)
        for k in range(3):
            cv2.imwrite(str(src / cam / f"shot_{k + 1}.jpg"), pattern(k))
    out = tmp_path / "s"
    assert main(["-q", "capture", "import", str(src), "--out", str(out), "--fps", "5", "--transfer", "link"]) == 0
    ses = read_session(out)
    assert ses.frames["a"][2].is_symlink() and ses.frames["a"][2].resolve() == (src / "a" / "shot_3.jpg").resolve()
    assert [decode(ses.image("b", k)) for k in range(3)] == [0, 1, 2]


def declare_rotation(path: Path, clockwise_deg: int) -> Path:
    """Declare a display rotation in an MP4 that OpenCV wrote (its ``VideoWriter`` cannot): the track header's
    (``tkhd``) transformation matrix, where phones and FFmpeg's ``-display_rotation`` put it."""
    import struct

    a, b = {90: (0, 1), 180: (-1, 0), 270: (0, -1)}[clockwise_deg]  # [[a, b], [-b, a]] in 16.16 fixed point
    data = bytearray(path.read_bytes())
    i = data.find(b"tkhd")
    assert i > 0 and data.find(b"tkhd", i + 4) < 0, "expected one video track"
    version = data[i + 4]
    # after the box's version/flags: times, track id, reserved, duration (v0 4-byte, v1 8-byte fields), then
    # 8 reserved bytes, layer, alternate group, volume, reserved (2 bytes each): the 3×3 matrix
    off = i + 8 + (32 if version == 1 else 20) + 16
    assert struct.unpack(">9i", data[off:off + 36])[-1] == 1 << 30, "tkhd matrix not found where expected"
    data[off:off + 36] = struct.pack(">9i", a << 16, b << 16, 0, -b << 16, a << 16, 0, 0, 0, 1 << 30)
    path.write_bytes(bytes(data))
    return path


def test_video_rotation_metadata_and_override(tmp_path):
    """Videos with a declared rotation: imported upright (rotated clockwise by it), the camera's size swapped;
    ``--rotate-deg`` overrides the metadata (also when the video is kept as it is with ``--transfer copy``)."""
    src = tmp_path / "src"
    src.mkdir()
    frames = list(range(4))
    declare_rotation(write_video(src / "port_0.mp4", frames), 90)
    write_video(src / "port_1.mp4", frames)
    declare_rotation(write_video(src / "port_2.mp4", frames), 270)
    cap = cv2.VideoCapture(str(src / "port_0.mp4"))
    assert cap.get(cv2.CAP_PROP_ORIENTATION_META) == 90  # OpenCV reads the declaration back
    cap.release()

    def green(block):
        return block[..., 1].mean() > 200 and block[..., 0].mean() < 50

    for transfer in ("decode", "copy"):
        out = tmp_path / transfer
        assert main(["-q", "capture", "import", str(src), "--out", str(out), "--rotate-deg", "port_2=0",
                     "--transfer", transfer]) == 0
        ses = read_session(out)
        m = read_json(out / "manifest.json")
        size = {c["name"]: c["size_wh"] for c in m["cameras"]}
        cams = m["import"]["cameras"]
        assert size == {"port_0": [H, W], "port_1": [W, H], "port_2": [W, H]}
        assert (cams["port_0"]["rotation_deg"], cams["port_0"]["rotation_from"]) == (90, "metadata")
        assert (cams["port_2"]["rotation_deg"], cams["port_2"]["rotation_from"]) == (0, "flag")
        assert cams["port_0"]["storage"] == "png"  # a rotated camera is decoded whatever --transfer says
        for k in frames:
            img = ses.image("port_0", k)
            assert img.shape == (W, H, 3)  # 90° clockwise: 48 wide, 64 tall, as the manifest says
            assert green(img[:16, -16:]) and not green(img[:16, :16])  # the top-left marker went top-right
            assert decode(cv2.rotate(img[:, :, ::-1], cv2.ROTATE_90_COUNTERCLOCKWISE)[:, :, ::-1]) == k
            for cam in ("port_1", "port_2"):  # port_2: its declared 270° overridden by --rotate-deg port_2=0
                img = ses.image(cam, k)
                assert img.shape == (H, W, 3) and green(img[:16, :16]) and decode(img) == k, (transfer, cam, k)
