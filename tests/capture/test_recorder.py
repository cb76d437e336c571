"""Recorder + audit: a complete 10-camera session, and each injected fault keeps every written frame."""

from __future__ import annotations

import errno
import threading

import numpy as np
import pytest

from hmdo_geom.capture.audit import audit_session, format_report
from hmdo_geom.capture.client import ClientOptions, TriggerClient
from hmdo_geom.capture.emulator import EmulatorOptions, TriggerEmulator
from hmdo_geom.capture.recorder import FrameWriter, ImageFormat, RecordOptions, record_session
from hmdo_geom.dataset import SessionLayout, read_session
from hmdo_geom.fileio import read_image, read_json

from .conftest import N_FRAMES

RATE = 40.0


def _record(out, cams, *, emu_opts=None, writer=None, via_serial=False, progress=None, stop_event=None,
            **opts):
    options = RecordOptions(n_frames=N_FRAMES, rate_hz=RATE, settle_s=0.3, **opts)
    with TriggerEmulator(emu_opts) as emu, TriggerClient(emu.port, ClientOptions(timeout_s=0.5)) as trig:
        return record_session(out, cams, trig, options, rig_name="synth",
                              pulse_source=None if via_serial else emu.subscribe, writer=writer,
                              progress=progress, stop_event=stop_event)


def _check_written_intact(root, world, fmt=".png"):
    """Every listed frame is on disk, decodes and equals what the camera released; nothing unlisted."""
    m = read_json(SessionLayout(root).manifest)
    listed = m["capture"]["recorded"]
    for ci, name in enumerate(world.rig.names):
        on_disk = sorted(int(p.stem) for p in (SessionLayout(root).cams / name).glob(f"*{fmt}"))
        assert on_disk == listed[name]
        assert not list((SessionLayout(root).cams / name).glob(".*"))  # no temp files left behind
        for k in listed[name]:
            img = read_image(SessionLayout(root).image(name, k, fmt))
            np.testing.assert_array_equal(img, world.image(k, ci))
    return listed


@pytest.mark.parametrize("via_serial", [False, True])
def test_complete_session_reads_back(tmp_path, sim_world, sim_cameras, via_serial):
    res = _record(tmp_path / "s", sim_cameras(), via_serial=via_serial)
    assert res.complete, res.faults
    assert all(v == list(range(N_FRAMES)) for v in res.written.values())
    _check_written_intact(tmp_path / "s", sim_world)
    session = read_session(tmp_path / "s")
    assert session.camera_names == sim_world.rig.names and session.n_frames == N_FRAMES
    assert session.image("cam_09", N_FRAMES - 1).shape == (96, 128, 3)
    ts = session.timestamps()
    assert len(ts) == 10 * N_FRAMES
    assert len(session.manifest.trigger_log) == N_FRAMES
    assert session.manifest.provenance["tool"] == "hmdo capture record"
    # one pulse triggers every camera: the simulated cameras latch the same edge time
    rep = audit_session(tmp_path / "s")
    assert rep.skew_max_s == 0.0
    assert all(c.n_found == N_FRAMES and not c.missing and not c.duplicates and not c.bad_files
               for c in rep.cameras)
    # the emulator's lateness is in the trigger log (a note), not a fault: the clean capture passes
    assert rep.ok, format_report(rep)
    m = read_json(SessionLayout(tmp_path / "s").manifest)
    assert set(m["capture"]["timestamp_source"].values()) == {"trigger"}


def test_jpeg_and_raw_formats(tmp_path, sim_world, sim_cameras):
    res = _record(tmp_path / "j", sim_cameras(), image_format=ImageFormat.JPEG, fsync=False)
    assert res.complete
    img = read_session(tmp_path / "j").image("cam_00", 2)
    assert np.abs(img.astype(int) - sim_world.image(2, 0).astype(int)).mean() < 6  # lossy but close
    res = _record(tmp_path / "r", sim_cameras(), image_format=ImageFormat.RAW)
    assert res.complete
    raw = np.load(SessionLayout(tmp_path / "r").image("cam_04", 5, ".npy"))
    np.testing.assert_array_equal(raw, sim_world.image(5, 4))
    assert audit_session(tmp_path / "r").cameras[4].n_found == N_FRAMES


def test_serial_cable_pulled(tmp_path, sim_world, sim_cameras):
    res = _record(tmp_path / "s", sim_cameras(), emu_opts=EmulatorOptions(disconnect_after=3))
    assert not res.complete and any("lost" in f for f in res.faults)
    listed = _check_written_intact(tmp_path / "s", sim_world)
    assert all(v == [0, 1, 2] for v in listed.values())  # the three pulses fired: every frame kept
    rep = audit_session(tmp_path / "s")
    assert not rep.ok and all(c.missing == list(range(3, N_FRAMES)) for c in rep.cameras)
    # the report of the last pulse may be lost with the link, as on a real cable pull
    assert set(range(3, N_FRAMES)) <= set(rep.trigger_missing) <= set(range(2, N_FRAMES))
    with pytest.raises(ValueError, match="expected 8 frames"):
        read_session(tmp_path / "s")  # the reader refuses an incomplete session


def test_camera_stops_delivering(tmp_path, sim_world, sim_cameras):
    res = _record(tmp_path / "s", sim_cameras({"cam_03": 5}))
    assert not res.complete and any("cam_03" in f for f in res.faults)
    listed = _check_written_intact(tmp_path / "s", sim_world)
    assert listed["cam_03"] == [0, 1, 2, 3, 4]
    assert all(listed[n] == list(range(N_FRAMES)) for n in sim_world.rig.names if n != "cam_03")
    rep = audit_session(tmp_path / "s")
    bad = [c.name for c in rep.cameras if c.missing]
    assert bad == ["cam_03"] and rep.cameras[3].missing == [5, 6, 7]
    assert any("cam_03: 3 of 8 frames missing: 5-7" in p for p in rep.problems)


class _FullDisk(FrameWriter):
    def __init__(self, options, after):
        super().__init__(options)
        self.after, self.n, self.lock = after, 0, threading.Lock()

    def write(self, path, image):
        with self.lock:
            self.n += 1
            full = self.n > self.after
        if full:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        super().write(path, image)


def test_disk_full(tmp_path, sim_world, sim_cameras):
    opts = RecordOptions(n_frames=N_FRAMES, rate_hz=RATE)
    res = _record(tmp_path / "s", sim_cameras(), writer=_FullDisk(opts, after=23))
    assert not res.complete and any("disk full" in f for f in res.faults)
    listed = _check_written_intact(tmp_path / "s", sim_world)
    assert sum(len(v) for v in listed.values()) == 23
    rep = audit_session(tmp_path / "s")
    assert not rep.ok and sum(len(c.missing) for c in rep.cameras) == 10 * N_FRAMES - 23


def test_ctrl_c_keeps_what_was_written(tmp_path, sim_world, sim_cameras):
    def progress(done, total):
        if done >= 30:
            raise KeyboardInterrupt

    res = _record(tmp_path / "s", sim_cameras(), progress=progress)
    assert res.interrupted and not res.complete
    listed = _check_written_intact(tmp_path / "s", sim_world)
    assert sum(len(v) for v in listed.values()) >= 30
    assert not audit_session(tmp_path / "s").ok


def test_refuses_existing_session_and_file_output(tmp_path, sim_cameras):
    assert _record(tmp_path / "s", sim_cameras()).complete
    with pytest.raises(ValueError, match="already holds a session"):
        _record(tmp_path / "s", sim_cameras())
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        _record(tmp_path / "f", sim_cameras())


def test_onboard_buffers_are_downloaded_after_the_take(tmp_path, sim_world, sim_cameras):
    cams = sim_cameras(onboard_buffer=True)
    res = _record(tmp_path / "s", cams)
    assert res.complete, res.faults
    _check_written_intact(tmp_path / "s", sim_world)
    assert read_session(tmp_path / "s").n_frames == N_FRAMES


def test_sigint_during_record_keeps_the_session(tmp_path):
    """A real Ctrl-C (SIGINT) to `hmdo capture record`: exit 130, every written frame listed."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from hmdo_geom.cli import main

    assert main(["-q", "synth", "rig", "--out", str(tmp_path / "rig.json"), "--cameras", "3"]) == 0
    out = tmp_path / "s"
    proc = subprocess.Popen([sys.executable, "-m", "hmdo_geom.cli", "-q", "capture", "record", "--rig",
                             str(tmp_path / "rig.json"), "--trigger", "emulate", "--cameras", "sim",
                             "--n-frames", "400", "--rate-hz", "20", "--out", str(out),
                             "--replay", str(_replay(tmp_path))],
                            stderr=subprocess.PIPE, text=True,
                            # a child inherits an ignored SIGINT, and Python then installs no KeyboardInterrupt
                            # handler: give it the default disposition whatever an earlier test left in pytest
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(list(out.glob("cams/*/*.png"))) < 6:
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    m = read_json(SessionLayout(out).manifest)
    assert any("interrupted" in f for f in m["capture"]["faults"])
    for name, idx in m["capture"]["recorded"].items():
        on_disk = sorted(int(p.stem) for p in (SessionLayout(out).cams / name).glob("*.png"))
        assert on_disk == idx and len(idx) < 400
        for k in idx:
            read_image(SessionLayout(out).image(name, k))
    assert sum(len(v) for v in m["capture"]["recorded"].values()) >= 6


def _replay(tmp_path):
    """A 3-camera folder of small images for the sim cameras to replay (no rendering in the subprocess)."""
    from hmdo_geom.fileio import write_png

    root = tmp_path / "replay"
    rng = np.random.default_rng(0)
    for c in range(3):
        for k in range(2):
            write_png(root / f"cam_{c:02d}" / f"{k:06d}.png", rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    return root
