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


# -- one surface: every renamed flag keeps its old spelling as a hidden, warning alias -------------------------

HAND = ("--rig", "r.json", "--out", "o")
RECORD = ("--rig", "r.json", "--trigger", "emulate", "--cameras", "sim", "--n-frames", "3", "--out", "o")
POSE = ("S", "--rig", "r.json", "--template", "t", "--masks", "m", "--out", "o")
DEFORM = ("S", "--rig", "r.json", "--template", "t", "--poses", "p", "--hands", "h", "--out", "o")
RECONSTRUCT = ("S", "--rig", "r.json", "--template", "t", "--out", "o")

#: (command, the rest of a valid command line, old spelling and values, new spelling and values)
RENAMED = [
    (("hand", "track"), ("S", *HAND), ("--model", "m.npz"), ("--hand-model", "m.npz")),
    (("hand", "personalise"), ("S", *HAND), ("--model", "m.npz"), ("--hand-model", "m.npz")),
    (("synth", "hand"), ("--out", "h.ply"), ("--model", "m.npz"), ("--hand-model-out", "m.npz")),
    (("object", "segment"), ("S", "--out", "m"), ("--model", "n.onnx"), ("--segment-model", "n.onnx")),
    (("object", "train-segmenter"), ("--template", "t", "--backgrounds", "b", "--out", "n.onnx"),
     ("--hands", "crops"), ("--hand-crops", "crops")),
    (("object", "train-segmenter"), ("--template", "t", "--backgrounds", "b", "--out", "n.onnx"),
     ("--size", "64"), ("--size-px", "64")),
    (("capture", "emulate-trigger"), (), ("--model", "X-1"), ("--trigger-model", "X-1")),
    (("capture", "emulate-trigger"), (), ("--duration", "5"), ("--duration-s", "5")),
    (("capture", "record"), RECORD, ("--rate", "30"), ("--rate-hz", "30")),
    (("capture", "record"), (*RECORD, "--rate-hz", "30"), ("--writers", "3"), ("--writer-threads", "3")),
    (("capture", "record"), (*RECORD, "--rate-hz", "30"), ("--timeout", "1"), ("--timeout-s", "1")),
    (("template", "fuse"), ("--out", "f.ply"), ("--scan", "scan"), ("scan",)),
    (("template", "fuse"), ("scan", "--out", "f.ply"), ("--voxel", "0.004"), ("--voxel-m", "0.004")),
    (("template", "fuse"), ("scan", "--out", "f.ply"), ("--depth-max", "1"), ("--depth-max-m", "1")),
    (("template", "fuse"), ("scan", "--out", "f.ply"), ("--crop-min", "0", "0", "0"), ("--crop-min-m", "0", "0", "0")),
    (("template", "fuse"), ("scan", "--out", "f.ply"), ("--crop-max", "1", "1", "1"), ("--crop-max-m", "1", "1", "1")),
    (("template", "fuse"), ("scan", "--out", "f.ply"), ("--intrinsics", "1", "2", "3", "4"),
     ("--intrinsics-px", "1", "2", "3", "4")),
    (("template", "repair"), ("--out", "t"), ("--mesh", "m.ply"), ("m.ply",)),
    (("template", "repair"), ("m.ply", "--out", "t"), ("--edge-length", "0.004"), ("--edge-length-m", "0.004")),
    (("template", "graph"), (), ("--template", "t"), ("t",)),
    (("template", "graph"), ("t",), ("--nodes", "30"), ("--graph-nodes", "30")),
    (("template", "check"), (), ("--template", "t"), ("t",)),
    (("template", "check"), (), ("--mesh", "m.ply"), ("m.ply",)),
    (("object", "pose"), POSE, ("--iterations", "5"), ("--generations", "5")),
    (("object", "pose"), POSE, ("--tracking-iterations", "2"), ("--tracking-generations", "2")),
    (("object", "deform"), DEFORM, ("--iterations", "3"), ("--deform-iterations", "3")),
    (("reconstruct",), RECONSTRUCT, ("--iterations", "5"), ("--generations", "5")),
    (("reconstruct",), RECONSTRUCT, ("--workers", "2"), ("--dask-workers", "2")),
    (("reconstruct",), RECONSTRUCT, ("--workers",), ("--dask-workers",)),
    (("calib", "board"), ("--out", "b.png"), ("--json", "b.json"), ("--board-json", "b.json")),
    (("calib", "board"), ("--out", "b.png"), ("--square", "0.04"), ("--square-m", "0.04")),
    (("calib", "board"), ("--out", "b.png"), ("--marker", "0.03"), ("--marker-m", "0.03")),
    (("calib", "charuco"), ("S", "--board", "b.json", "--out", "r.json"), ("--workers", "3"), ("--threads", "3")),
    (("calib", "intrinsics"), ("S", "--board", "b.json", "--out", "r.json"), ("--workers", "3"), ("--threads", "3")),
    (("calib", "check"), ("r.json", "S"), ("--workers", "3"), ("--threads", "3")),
    (("calib", "check"), ("r.json", "S"), ("--truth", "t.json"), ("--truth-rig", "t.json")),
    (("object", "train-segmenter"), ("--template", "t", "--backgrounds", "b", "--out", "n.onnx"),
     ("--steps", "5"), ("--train-steps", "5")),
    (("calib", "sfm"), ("S", "--out", "r.json"), ("--known-distance", "a", "b", "0.5"),
     ("--known-distance-m", "a", "b", "0.5")),
    (("synth", "rig"), ("--out", "r.json"), ("--size", "640", "480"), ("--size-px", "640", "480")),
    (("synth", "rig"), ("--out", "r.json"), ("--radius", "0.6", "0.7"), ("--radius-m", "0.6", "0.7")),
    (("synth", "render"), ("--rig", "r.json", "--kind", "tiger", "--out", "s"), ("--noise", "3"), ("--noise-dn", "3")),
    (("synth", "board"), ("--rig", "r.json", "--out", "s"), ("--noise", "3"), ("--noise-dn", "3")),
    (("synth", "board"), ("--rig", "r.json", "--out", "s"), ("--max-tilt", "40"), ("--max-tilt-deg", "40")),
    (("synth", "board"), ("--rig", "r.json", "--out", "s"), ("--spread", "0.3"), ("--spread-m", "0.3")),
    (("synth", "board"), ("--rig", "r.json", "--out", "s"), ("--min-height", "0.1"), ("--min-height-m", "0.1")),
    (("synth", "scan"), ("--doll", "rat", "--out", "s"), ("--size", "96", "72"), ("--size-px", "96", "72")),
    (("synth", "scan"), ("--doll", "rat", "--out", "s"), ("--radius", "0.4"), ("--radius-m", "0.4")),
]


@pytest.fixture(scope="module")
def parser():
    from hmdo_geom.cli import build_parser

    return build_parser()


@pytest.mark.parametrize("command, rest, old, new", RENAMED, ids=[f"{' '.join(c)} {o[0]}" for c, _, o, _ in RENAMED])
def test_old_spelling_is_a_hidden_warning_alias(parser, caplog, capsys, command, rest, old, new):
    import logging
    import re

    from hmdo_geom.cli import parse_args

    with caplog.at_level(logging.WARNING, logger="hmdo"):
        by_new = parse_args([*command, *rest, *new], parser)
        assert not caplog.records
        by_old = parse_args([*command, *rest, *old], parser)
    assert vars(by_old) == vars(by_new)
    assert any(old[0] in r.getMessage() and "deprecated" in r.getMessage() for r in caplog.records)
    with pytest.raises(SystemExit):
        parse_args([*command, "--help"], parser)
    help_text = capsys.readouterr().out
    assert re.search(rf"(?<![\w-]){re.escape(old[0])}(?![\w-])", help_text) is None
    if new[0].startswith("--"):
        assert new[0] in help_text
    assert "example:" in help_text


@pytest.mark.parametrize("argv", [["template", "graph"], ["template", "graph", "t", "--template", "t"]])
def test_positional_input_or_its_old_flag_exactly_once(parser, capsys, argv):
    from hmdo_geom.cli import parse_args

    with pytest.raises(SystemExit) as exc:
        parse_args(argv, parser)
    assert exc.value.code == 2 and "TEMPLATE" in capsys.readouterr().err


def _subcommands(p) -> list:
    """The parsers of ``p``'s subcommands, depth first (``p`` itself when it has none)."""
    import argparse

    subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    return [p] if not subs else [q for s in subs for c in s.choices.values() for q in _subcommands(c)]


def test_examples_use_no_deprecated_spelling(parser, caplog, capsys):
    """Every command's --help example parses without a deprecation warning."""
    import logging
    import re
    import shlex

    from hmdo_geom.cli import parse_args

    examples = [line.strip() for p in _subcommands(parser) for line in (p.epilog or "").splitlines()
                if line.strip().startswith("hmdo ")]
    assert len(examples) > 30
    for example in examples:
        caplog.clear()
        command = re.split(r"\s[>|]\s", example.split("#")[0])[0]  # the hmdo part of a shell line
        with caplog.at_level(logging.WARNING, logger="hmdo"):
            parse_args(shlex.split(command)[1:], parser)  # an example that does not parse exits 2: a failure
        assert not [r for r in caplog.records if "deprecated" in r.getMessage()], example
