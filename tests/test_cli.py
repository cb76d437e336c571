import json
import subprocess
import sys
from pathlib import Path

import pytest

from hmdo_geom.cli import main
from hmdo_geom.dataset import read_session
from hmdo_geom.rig import load_rig


def run(args, capsys):
    rc = main(args)
    cap = capsys.readouterr()
    return rc, cap.err


def test_synth_rig_and_render(tmp_path, capsys):
    rig_path = tmp_path / "rig.json"
    assert run(["-q", "synth", "rig", "--out", str(rig_path), "--cameras", "3"], capsys)[0] == 0
    assert len(load_rig(rig_path)) == 3
    box = tmp_path / "box.obj"
    box.write_text("v -0.05 -0.05 0\nv 0.05 -0.05 0\nv 0.05 0.05 0\nv -0.05 0.05 0\n"
                   "v -0.05 -0.05 0.1\nv 0.05 -0.05 0.1\nv 0.05 0.05 0.1\nv -0.05 0.05 0.1\n"
                   "f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\n"
                   "f 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n")
    out = tmp_path / "session"
    rc, _ = run(["-q", "synth", "render", "--rig", str(rig_path), "--doll", str(box), "--out", str(out),
                 "--n-frames", "2", "--scale", "0.0625"], capsys)
    assert rc == 0
    assert read_session(out).n_frames == 2
    assert (out / "contact_sheet.png").is_file()
    report = json.loads((out / "render_report.json").read_text())
    assert all(v["object_pixels"] > 0 for v in report["last_frame_views"].values())


@pytest.mark.parametrize("args, message", [
    (["synth", "render", "--rig", "{tmp}/nope.json", "--kind", "tiger", "--out", "{tmp}/s"], "nope.json: no such file"),
    (["synth", "render", "--rig", "{tmp}/bad.json", "--kind", "tiger", "--out", "{tmp}/s"],
     r"bad.json: cameras[0].K: missing field"),
    (["synth", "doll", "--kind", "unicorn", "--out", "{tmp}/u.ply"], "unknown doll kind 'unicorn'"),
    (["synth", "doll", "--kind", "tiger", "--vertices", "50", "--out", "{tmp}/u.ply"],
     "target_vertices must lie in [6000, 12500]"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, args, message):
    (tmp_path / "bad.json").write_text(json.dumps({"schema_version": 1, "cameras": [
        {"name": "a", "size_wh": [10, 10], "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 0]}]}))
    rc, err = run([a.format(tmp=tmp_path) for a in args], capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hmdo: error: ") and message in lines[0]
    assert not (tmp_path / "s").exists() and not (tmp_path / "u.ply").exists()


def test_console_entry_point_help_has_examples(tmp_path):
    exe = Path(sys.executable).with_name("hmdo")
    for cmd in (["--help"], ["synth", "--help"], ["synth", "rig", "--help"], ["synth", "doll", "--help"],
                ["synth", "render", "--help"]):
        out = subprocess.run([str(exe), *cmd], capture_output=True, text=True, check=True).stdout
        assert "example" in out
    bad = subprocess.run([str(exe), "synth", "rig"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--out" in bad.stderr


def test_add_group_shares_one_group_between_packages():
    import argparse

    from hmdo_geom.cli import add_command, add_group

    parser = argparse.ArgumentParser(prog="hmdo")
    groups = parser.add_subparsers(dest="group")
    a = add_group(groups, "object", help="object stages", description="d", examples=["hmdo object segment S"])
    add_command(a, "segment", lambda args: 3, help="segment", example="hmdo object segment S")
    b = add_group(groups, "object", help="object stages", description="d", examples=["hmdo object pose S"])
    add_command(b, "pose", lambda args: 4, help="pose", example="hmdo object pose S")
    assert a is b
    assert parser.parse_args(["object", "segment"]).func(None) == 3
    assert parser.parse_args(["object", "pose"]).func(None) == 4
    assert "hmdo object pose S" in groups.choices["object"].epilog
