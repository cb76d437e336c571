"""Audit verdicts: a clean session passes, each known fault fails, and a clean capture under CPU load passes."""

from __future__ import annotations

import csv
import shutil

import pytest

from hmdo_geom.capture.audit import AuditOptions, audit_session, format_report, trigger_timing
from hmdo_geom.capture.client import TriggerClient
from hmdo_geom.capture.emulator import EmulatorOptions, TriggerEmulator
from hmdo_geom.capture.host_load import cpu_load
from hmdo_geom.capture.recorder import RecordOptions, record_session
from hmdo_geom.dataset import SessionLayout
from hmdo_geom.fileio import read_json, write_json

from .conftest import N_FRAMES

RATE = 40.0
PERIOD = 1 / RATE


@pytest.fixture(scope="module")
def good_session(tmp_path_factory, sim_world):
    from hmdo_geom.synth.camera_backend import SimCamera

    root = tmp_path_factory.mktemp("audit") / "good"
    cams = [SimCamera(sim_world, i) for i in range(len(sim_world.rig))]
    with TriggerEmulator() as emu, TriggerClient(emu.port) as trig:
        res = record_session(root, cams, trig, RecordOptions(n_frames=N_FRAMES, rate_hz=RATE),
                             pulse_source=emu.subscribe)
    assert res.complete
    # replace the real (machine-jittered) times by ideal ones, so every verdict below is analytic
    _edit_rows(root, lambda rows: [[fr, cam, f"{int(fr) * PERIOD:.9f}"] for fr, cam, _ in rows])
    _edit_manifest(root, lambda m: m.update(trigger_log=[{**p, "device_time_s": p["index"] * PERIOD}
                                                         for p in m["trigger_log"]]))
    return root


def _copy(src, tmp_path):
    dst = tmp_path / "s"
    shutil.copytree(src, dst)
    return dst


def _edit_rows(root, fn):
    path = SessionLayout(root).timestamps
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    rows = [rows[0]] + fn(rows[1:])
    with open(path, "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(rows)


def _edit_manifest(root, fn):
    m = read_json(SessionLayout(root).manifest)
    fn(m)
    write_json(SessionLayout(root).manifest, m)


def _shift(camera, dt_of_frame):
    """A row editor adding ``dt_of_frame(k)`` seconds to ``camera``'s timestamp of frame k."""
    return lambda rows: [[fr, cam, f"{float(t) + (dt_of_frame(int(fr)) if cam == camera else 0.0):.9f}"]
                         for fr, cam, t in rows]


def _problems(root, **opts):
    rep = audit_session(root, AuditOptions(**opts))
    return rep, " | ".join(rep.problems)


def test_good_session_passes(good_session):
    rep = audit_session(good_session)
    assert rep.ok, format_report(rep)
    assert rep.skew_max_s == 0 and rep.skew_cameras == 10
    assert all(c.timestamp_source == "trigger" and c.trigger_residual_max_s < 1e-9 for c in rep.cameras)
    assert rep.trigger_pulses == N_FRAMES and not rep.trigger_missing and rep.schedule_from == "trigger log"
    assert rep.trigger_late_max_s < 1e-9 and not rep.notes
    assert "verdict: OK" in format_report(rep)


def test_missing_and_empty_files(good_session, tmp_path):
    root = _copy(good_session, tmp_path)
    lay = SessionLayout(root)
    lay.image("cam_02", 4).unlink()
    lay.image("cam_05", 1).write_bytes(b"")
    rep = audit_session(root)
    assert not rep.ok
    assert rep.cameras[2].missing == [4]
    assert any("cam_02/000004.png (listed, absent)" in b for b in rep.cameras[2].bad_files)
    assert rep.cameras[5].bad_files == ["cams/cam_05/000001.png"]


def test_duplicate_frames(good_session, tmp_path):
    root = _copy(good_session, tmp_path)
    _edit_rows(root, lambda rows: rows + [["6", "cam_01", rows[0][2]]])  # a second row for (6, cam_01)
    shutil.copy(SessionLayout(root).image("cam_04", 2), SessionLayout(root).cams / "cam_04" / "000002.jpg")
    rep, text = _problems(root)
    assert rep.cameras[1].duplicates == [6] and rep.cameras[4].duplicates == [2]
    assert "cam_01: duplicate frame indices 6" in text and "cam_04: duplicate frame indices 2" in text


def test_one_late_frame_skews_and_leaves_the_pulse(good_session, tmp_path):
    root = _copy(good_session, tmp_path)
    _edit_rows(root, _shift("cam_07", lambda k: 0.4 * PERIOD if k == 3 else 0.0))
    rep, text = _problems(root)
    assert rep.skew_max_s == pytest.approx(0.4 * PERIOD, abs=1e-6)
    assert rep.cameras[7].trigger_residual_max_s == pytest.approx(0.4 * PERIOD, abs=1e-6)
    assert rep.cameras[6].trigger_residual_max_s == pytest.approx(0.0, abs=1e-9)
    assert "inter-camera skew" in text and "cam_07: latched timestamps" in text
    loose = audit_session(root, AuditOptions(max_skew_s=0.1, max_latch_error_s=0.1))
    assert loose.ok, loose.problems


def test_skew_beyond_tolerance(good_session, tmp_path):
    root = _copy(good_session, tmp_path)
    _edit_rows(root, _shift("cam_02", lambda k: 0.003))  # one camera latching 3 ms after the edge, every frame
    rep, text = _problems(root)
    assert rep.skew_max_s == pytest.approx(0.003, abs=1e-6)
    assert "inter-camera skew 3.000 ms exceeds 2.000 ms" in text and "cam_02: latched timestamps 3.00 ms" in text
    assert rep.cameras[2].slip_frames == 0


def test_drifting_camera_clock(good_session, tmp_path):
    root = _copy(good_session, tmp_path)
    _edit_rows(root, _shift("cam_06", lambda k: 0.01 * k * PERIOD))  # a clock 1 % fast: 1.75 ms off at frame 7
    rep, text = _problems(root)
    assert rep.cameras[6].trigger_residual_max_s == pytest.approx(0.07 * PERIOD, abs=1e-6)
    assert "cam_06: latched timestamps 1.75 ms off" in text


def test_camera_a_frame_late(good_session, tmp_path):
    """cam_08 missed pulse 0 and numbered its frames from the next: frame k carries pulse k+1's time."""
    root = _copy(good_session, tmp_path)
    _edit_rows(root, _shift("cam_08", lambda k: PERIOD))
    rep, text = _problems(root)
    assert rep.cameras[8].slip_frames == 1 and all(c.slip_frames == 0 for c in rep.cameras if c.name != "cam_08")
    assert "cam_08: frames matched 1 pulse(s) late" in text


def test_missing_pulses_in_the_log(good_session, tmp_path):
    root = _copy(good_session, tmp_path)
    _edit_manifest(root, lambda m: m.update(trigger_log=[p for p in m["trigger_log"] if p["index"] not in (2, 3)]))
    rep, text = _problems(root)
    assert rep.trigger_missing == [2, 3] and "trigger log: 2 of 8 pulses unreported: 2-3" in text
    _edit_manifest(root, lambda m: m.update(trigger_log=[]))
    rep, text = _problems(root)
    assert rep.schedule_from == "camera timestamps" and "trigger log: empty" in text


@pytest.mark.parametrize(("late", "verdict"), [
    (lambda k: 0.02 if k % 3 == 1 else 0.0, "ok"),               # 20 ms late, not accumulated: a note
    (lambda k: 0.3 if k == 5 else 0.0, "stalled"),               # 300 ms behind: the generator stalled
    (lambda k: -0.005 if k == 4 else 0.0, "before its schedule"),  # 5 ms early: never on a working device
    (lambda k: 0.03 if k == 2 else 0.0, "not after"),              # pulse 3 fired before pulse 2
])
def test_trigger_timing(good_session, tmp_path, late, verdict):
    root = _copy(good_session, tmp_path)
    _edit_manifest(root, lambda m: m.update(trigger_log=[{**p, "device_time_s": p["device_time_s"] + late(p["index"])}
                                                         for p in m["trigger_log"]]))
    # the cameras latched the same edges as the log says
    _edit_rows(root, lambda rows: [[fr, cam, f"{float(t) + late(int(fr)):.9f}"] for fr, cam, t in rows])
    rep, text = _problems(root)
    if verdict == "ok":
        assert rep.ok, text
        assert rep.notes and "emulated trigger" in rep.notes[0]
    else:
        assert not rep.ok and verdict in text and all("trigger timing" in p for p in rep.problems)


def test_a_hardware_generator_late_by_a_quarter_period_fails(good_session, tmp_path):
    """The emulator's 20 ms lateness is a note; the same log from a crystal-timed generator is a fault."""
    root = _copy(good_session, tmp_path)
    late = lambda k: 0.02 if k % 3 == 1 else 0.0  # noqa: E731
    _edit_manifest(root, lambda m: m.update(trigger_log=[{**p, "device_time_s": p["device_time_s"] + late(p["index"])}
                                                         for p in m["trigger_log"]]))
    _edit_rows(root, lambda rows: [[fr, cam, f"{float(t) + late(int(fr)):.9f}"] for fr, cam, t in rows])
    assert _problems(root)[0].ok  # recorded through the emulator (firmware 1.0-emu)
    _edit_manifest(root, lambda m: m["capture"]["trigger"].update(firmware="1.0"))
    rep, text = _problems(root)
    assert not rep.ok and "a quarter period" in text and "6.25 ms" in text


def test_an_imported_recording_without_a_trigger_log_is_judged_on_its_timestamps(good_session, tmp_path):
    root = _copy(good_session, tmp_path)
    _edit_manifest(root, lambda m: m.update({"trigger_log": [], "import": {"source": "elsewhere"}}))
    rep, text = _problems(root)
    assert rep.ok, text
    assert rep.schedule_from == "camera timestamps" and "an imported recording" in rep.notes[0]
    _edit_rows(root, _shift("cam_03", lambda k: 0.3 * PERIOD if k == 4 else 0.0))  # beyond 0.25 of the period
    rep, text = _problems(root)
    assert not rep.ok and "cam_03" in text


def test_host_stamped_cameras(good_session, tmp_path):
    """Host receive times: latency removed, jitter judged against 0.25 period, a slip against the others."""
    root = _copy(good_session, tmp_path)
    _edit_manifest(root, lambda m: m["capture"].update(timestamp_source={c["name"]: "host" for c in m["cameras"]}))
    _edit_rows(root, lambda rows: [[fr, cam, f"{float(t) + 0.004 + 0.001 * (int(fr) % 2):.9f}"]
                                   for fr, cam, t in rows])
    rep, text = _problems(root)
    assert rep.ok, text
    assert rep.skew_cameras == 0  # receive times are not capture times
    assert all(c.latency_median_s == pytest.approx(0.0045, abs=6e-4) for c in rep.cameras)
    _edit_rows(root, _shift("cam_03", lambda k: PERIOD))           # cam_03 a frame late
    _edit_rows(root, _shift("cam_05", lambda k: 0.1 * k * PERIOD))  # cam_05's receive times drift 10 %
    rep, text = _problems(root)
    assert "cam_03: frames matched 1 pulse(s) late" in text
    assert "cam_05: host timestamps drift" in text


def test_trigger_timing_of_a_log():
    tt = trigger_timing({0: 0.0, 1: 0.026, 2: 0.05, 4: 0.1}, 40.0)
    assert tt.late_max_s == pytest.approx(0.001) and tt.early_max_s == 0.0
    assert tt.interval_min_s == pytest.approx(0.024) and tt.out_of_order == ()


def test_not_a_session(tmp_path):
    with pytest.raises(FileNotFoundError):
        audit_session(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        audit_session(tmp_path / "empty")


def _record(root, world, *, via_serial, n=20, rate=30.0, stop_after=None, emu_opts=None):
    from hmdo_geom.synth.camera_backend import SimCamera

    stop_after = stop_after or {}
    cams = [SimCamera(world, i, stop_after=stop_after.get(name)) for i, name in enumerate(world.rig.names)]
    with TriggerEmulator(emu_opts) as emu, TriggerClient(emu.port) as trig:
        return record_session(root, cams, trig, RecordOptions(n_frames=n, rate_hz=rate, settle_s=0.5, fsync=False),
                              pulse_source=None if via_serial else emu.subscribe)


@pytest.mark.parametrize("via_serial", [False, True])
def test_clean_capture_under_cpu_load_passes(tmp_path, sim_world, via_serial):
    """10 cameras, 20 frames at 30 Hz with two busy loops beside it: the emulator runs late, the audit passes."""
    with cpu_load(2):
        res = _record(tmp_path / "s", sim_world, via_serial=via_serial)
    assert res.complete, res.faults
    rep = audit_session(tmp_path / "s")
    assert rep.ok, format_report(rep)
    assert rep.skew_max_s < 1e-6 and all(c.trigger_residual_max_s < 1e-5 for c in rep.cameras)


def test_faults_under_cpu_load_fail(tmp_path, sim_world):
    with cpu_load(2):
        _record(tmp_path / "stop", sim_world, via_serial=False, n=12, stop_after={"cam_04": 5})
        _record(tmp_path / "cable", sim_world, via_serial=False, n=12, emu_opts=EmulatorOptions(disconnect_after=4))
    rep, text = _problems(tmp_path / "stop")
    assert "cam_04: 7 of 12 frames missing: 5-11" in text
    rep, text = _problems(tmp_path / "cable")
    assert all(c.missing == list(range(4, 12)) for c in rep.cameras) and "lost after" in text
