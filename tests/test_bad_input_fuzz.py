"""Bad input never escapes as a traceback: mutated rig.json, board.json, kp2d.json and manifest.json through their
loaders and the command line (property-based, hypothesis).

Each example takes a valid document, replaces one value anywhere in its tree (or deletes a key, or truncates or
garbles the bytes) and feeds it on. A loader must accept it or raise ``ValueError`` / ``FileNotFoundError`` naming
the file; the CLI must exit with its verdict or 2, with one ``hmdo: error:`` line on stderr for 2 and never a
traceback. 60 examples per document (240 in all, the same on every run: ``derandomize``); ``pytest
--hypothesis-show-statistics`` prints them. Found and fixed by it: camera names that are not strings in a
manifest (a TypeError from path joining), trigger-log entries that are not objects.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hmdo_geom.cli import main
from hmdo_geom.dataset import SessionManifest, read_session
from hmdo_geom.hand.kp2d import read_kp2d
from hmdo_geom.rig import Rig, load_rig, rig_to_dict
from hmdo_geom.synth.rig import SynthRigOptions, make_rig

LEAF = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                 st.text(max_size=6), st.just([]), st.just({}), st.lists(st.integers(-3, 3), max_size=4),
                 st.just([["x"]]), st.just({"a": 1}))
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,  # the same examples every run
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _paths(doc, prefix=()):
    """Every path into a JSON tree (keys and list indices), the root's children first."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out += _paths(v, prefix + (k,))
    return out


@st.composite
def mutated(draw, doc):
    """``doc`` with one value replaced or one key deleted, or its text truncated / garbled (bytes)."""
    kind = draw(st.sampled_from(["replace", "replace", "replace", "delete", "truncate", "garble"]))
    if kind in ("truncate", "garble"):
        raw = json.dumps(doc).encode()
        if kind == "truncate":
            return raw[:draw(st.integers(0, max(len(raw) - 1, 0)))]
        i = draw(st.integers(0, len(raw) - 1))
        return raw[:i] + draw(st.sampled_from([b"\xff", b"\x00", b"]", b"{", b"\xe9"])) + raw[i + 1:]
    paths = _paths(doc)
    path = draw(st.sampled_from(paths[:60] + paths[60::max(1, len(paths) // 60)]))
    new = copy.deepcopy(doc)
    node = new
    for k in path[:-1]:
        node = node[k]
    if kind == "delete" and isinstance(node, dict):
        del node[path[-1]]
    else:
        node[path[-1]] = draw(LEAF)
    return json.dumps(new, allow_nan=True).encode()


@pytest.fixture(scope="module")
def rig() -> Rig:
    return make_rig(SynthRigOptions(n_cameras=2), seed=0)


def _loads_or_says_why(load, path):
    try:
        load(path)
    except (ValueError, FileNotFoundError) as exc:
        assert str(path) in str(exc).splitlines()[0], exc


def _cli_exits_cleanly(argv, capsys, verdicts=(0,)):
    """``verdicts``: the exit codes the command gives on input it read (``capture audit``: 1 when the audit fails)."""
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc in (*verdicts, 2) and "Traceback" not in "\n".join(err), (rc, err)
    if rc == 2:
        errors = [line for line in err if line.startswith("hmdo: error:")]
        assert len(errors) == 1 and "Traceback" not in "\n".join(err), err


@given(data=st.data())
@SETTINGS
def test_a_mutated_rig_json_is_read_or_refused_by_name(rig, tmp_path, capsys, data):
    path = tmp_path / "rig.json"
    path.write_bytes(data.draw(mutated(rig_to_dict(rig))))
    _loads_or_says_why(load_rig, path)
    _cli_exits_cleanly(["-q", "calib", "convert", str(path), "--to", "colmap", "--out", str(tmp_path / "colmap")],
                       capsys)


@given(data=st.data())
@SETTINGS
def test_a_mutated_board_json_is_read_or_refused_by_name(tmp_path, capsys, data):
    from calibration.boards import Board, load_board

    path = tmp_path / "board.json"
    path.write_bytes(data.draw(mutated(Board().to_dict())))
    _loads_or_says_why(load_board, path)
    (tmp_path / "views").mkdir(exist_ok=True)
    _cli_exits_cleanly(["-q", "calib", "charuco", str(tmp_path / "views"), "--board", str(path), "--out",
                        str(tmp_path / "rig.json")], capsys)


def _kp2d_doc(rig) -> dict:
    pts = np.linspace([10.0, 20.0], [200.0, 150.0], 21)
    views = {c.name: [{"hand": "right", "points": pts.tolist(), "confidence": [0.9] * 21}] for c in rig}
    return {"schema_version": 1, "backend": "file", "cameras": rig.names, "hands": ["right"],
            "frames": [{"frame": k, "views": views} for k in range(2)]}


@given(data=st.data())
@SETTINGS
def test_a_mutated_kp2d_json_is_read_or_refused_by_name(rig, tmp_path, data):
    path = tmp_path / "kp2d.json"
    path.write_bytes(data.draw(mutated(_kp2d_doc(rig))))
    _loads_or_says_why(lambda p: read_kp2d(p, camera_names=rig.names), path)


@given(data=st.data())
@SETTINGS
def test_a_mutated_manifest_is_read_or_refused_by_name(rig, tmp_path, capsys, data):
    session = tmp_path / "session"
    (session / "cams").mkdir(parents=True, exist_ok=True)
    doc = SessionManifest(rig_name="r", fps=30.0, n_frames=2, cameras=[{"name": n, "serial": ""} for n in rig.names],
                          trigger_log=[{"pulse": 0, "t": 0.0}], provenance={"tool": "test"}).to_dict()
    (session / "manifest.json").write_bytes(data.draw(mutated(doc)))
    _loads_or_says_why(lambda p: read_session(p.parent), session / "manifest.json")
    _cli_exits_cleanly(["-q", "capture", "audit", str(session)], capsys, verdicts=(0, 1))
