"""``hmdo capture``: help with examples, exit codes, record → audit from the shell."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from hmdo_geom.capture.client import TriggerClient
from hmdo_geom.cli import main


@pytest.fixture(scope="module")
def rig_json(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig") / "rig.json"
    assert main(["-q", "synth", "rig", "--out", str(path)]) == 0
    return path


@pytest.mark.parametrize("cmd", ["emulate-trigger", "record", "audit"])
def test_help_has_an_example(cmd, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["capture", cmd, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "example:" in out and f"hmdo capture {cmd}" in out


def test_record_then_audit(tmp_path, rig_json, capsys):
    out = tmp_path / "session"
    rc = main(["-q", "capture", "record", "--rig", str(rig_json), "--trigger", "emulate", "--cameras", "sim",
               "--n-frames", "4", "--rate-hz", "40", "--out", str(out)])
    assert rc == 0
    # default tolerances: a loaded machine delays the emulator's pulses, which the trigger log records
    assert main(["-q", "capture", "audit", str(out), "--json", str(tmp_path / "a.json")]) == 0
    assert "verdict: OK" in capsys.readouterr().out
    report = json.loads((tmp_path / "a.json").read_text())
    assert report["ok"] and len(report["cameras"]) == 10


def test_faulty_record_exits_1_and_audit_fails(tmp_path, rig_json, capsys):
    out = tmp_path / "session"
    rc = main(["-q", "capture", "record", "--rig", str(rig_json), "--trigger", "emulate", "--cameras", "sim",
               "--n-frames", "5", "--rate-hz", "40", "--out", str(out), "--stop-camera-after", "cam_01=2"])
    assert rc == 1
    assert "capture incomplete" in capsys.readouterr().err
    assert main(["-q", "capture", "audit", str(out)]) == 1
    assert "cam_01: 3 of 5 frames missing: 2-4" in capsys.readouterr().out


@pytest.mark.parametrize("extra", [
    ["--rate-hz", "500"], ["--n-frames", "0"], ["--trigger", "/dev/does-not-exist"], ["--trigger", "loop://"],
    ["--stop-camera-after", "cam_01"], ["--cameras", "opencv"], ["--rig", "missing.json"],
])
def test_bad_input_exits_2(tmp_path, rig_json, extra, capsys):
    args = {"--rig": str(rig_json), "--trigger": "emulate", "--cameras": "sim", "--n-frames": "3", "--rate-hz": "30",
            "--out": str(tmp_path / "s")}
    for k, v in zip(extra[::2], extra[1::2], strict=True):
        args[k] = v
    if len(extra) == 1:
        args[extra[0]] = ""
    argv = ["-q", "capture", "record"] + [x for kv in args.items() for x in kv if x != ""]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hmdo: error:")


def test_audit_missing_session_exits_2(tmp_path, capsys):
    assert main(["capture", "audit", str(tmp_path / "nope")]) == 2
    assert "no such session folder" in capsys.readouterr().err


def test_emulate_trigger_process(tmp_path):
    port_file = tmp_path / "port.txt"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "hmdo_geom.cli", "-q", "capture", "emulate-trigger",
                             "--port-file", str(port_file), "--duration-s", "20", "--serial", "SN-CLI"],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/") and port_file.read_text().strip() == port
        with TriggerClient(port) as c:
            assert c.identify().serial == "SN-CLI"
            c.configure(rate_hz=50, count=3)
            c.arm()
            c.start()
            assert c.wait_done(20) and [p.index for p in c.pulses] == [0, 1, 2]
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert time.monotonic() > 0
