"""Audit verdicts on a good session and on sessions damaged in known ways."""

from __future__ import annotations

import csv
import shutil

import pytest

from hmdo_geom.capture.audit import AuditOptions, audit_session, format_report
from hmdo_geom.capture.client import TriggerClient
from hmdo_geom.capture.emulator import TriggerEmulator
from hmdo_geom.capture.recorder import RecordOptions, record_session
from hmdo_geom.dataset import SessionLayout
from hmdo_geom.fileio import read_json, write_json

from .conftest import N_FRAMES


@pytest.fixture(scope="module")
def good_session(tmp_path_factory, sim_world):
    from hmdo_geom.synth.camera_backend import SimCamera

    root = tmp_path_factory.mktemp("audit") / "good"
    cams = [SimCamera(sim_world, i) for i in range(len(sim_world.rig))]
    with TriggerEmulator() as emu, TriggerClient(emu.port) as trig:
        res = record_session(root, cams, trig, RecordOptions(n_frames=N_FRAMES, rate_hz=40.0),
                             pulse_source=emu.subscribe)
    assert res.complete
    # replace the real (machine-jittered) times by ideal ones, so every verdict below is analytic
    _edit_rows(root, lambda rows: [[fr, cam, f"{int(fr) / 40.0 + 0.001:.9f}"] for fr, cam, _ in rows])
    m = read_json(SessionLayout(root).manifest)
    m["trigger_log"] = [{**p, "device_time_s": p["index"] / 40.0} for p in m["trigger_log"]]
    write_json(SessionLayout(root).manifest, m)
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


def test_good_session_passes(good_session):
    rep = audit_session(good_session)
    assert rep.ok, format_report(rep)
    assert rep.skew_max_s == 0 and all(c.jitter_max_s < 1e-6 and c.trigger_residual_max_s < 1e-6 for c in rep.cameras)
    assert rep.trigger_pulses == N_FRAMES and not rep.trigger_missing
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


def test_duplicates_skew_and_jitter(good_session, tmp_path):
    root = _copy(good_session, tmp_path)
    period = 1 / 40.0

    def damage(rows):
        out = []
        for fr, cam, t in rows:
            t = float(t)
            if cam == "cam_07" and fr == "3":
                t += 0.4 * period  # one late frame on one camera: skew, jitter and trigger residual
            out.append([fr, cam, f"{t:.9f}"])
        out.append(["6", "cam_01", out[0][2]])  # a second row for (6, cam_01)
        return out

    _edit_rows(root, damage)
    rep = audit_session(root)
    assert rep.cameras[1].duplicates == [6]
    assert rep.skew_max_s == pytest.approx(0.4 * period, abs=1e-6)
    assert rep.cameras[7].jitter_max_s == pytest.approx(0.4 * period, abs=1e-6)
    assert rep.cameras[7].trigger_residual_max_s == pytest.approx(0.4 * period, abs=1e-6)
    assert rep.cameras[6].jitter_max_s == pytest.approx(0.0, abs=1e-6)
    text = " ".join(rep.problems)
    assert "inter-camera skew" in text and "cam_07: timestamp jitter" in text and "cam_01: duplicate" in text
    # loose tolerances accept the late frame (but never the duplicate)
    loose = audit_session(root, AuditOptions(max_skew_s=0.1, max_jitter_frac=0.9, max_trigger_residual_frac=0.9))
    assert [p for p in loose.problems if "duplicate" not in p] == []


def test_not_a_session(tmp_path):
    with pytest.raises(FileNotFoundError):
        audit_session(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        audit_session(tmp_path / "empty")
