"""The one ``--frames a:b`` syntax (``hmdo_geom.frame_range``) and the ``--n-frames`` counts with their old spelling."""

from __future__ import annotations

import logging

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hmdo_geom.cli import main
from hmdo_geom.frame_range import FrameRange, parse_frames


def test_the_forms_of_a_range():
    assert parse_frames("2:5") == FrameRange(2, 5) and parse_frames(":3") == FrameRange(None, 3)
    assert parse_frames("7:") == FrameRange(7, None) and parse_frames("4") == FrameRange(4, 5)
    assert parse_frames(None) is None and parse_frames("  ") is None
    assert FrameRange(2, 5).select(range(10)) == [2, 3, 4] and FrameRange(8, None).select([9, 3, 8]) == [8, 9]
    assert str(FrameRange(3, None)) == "3:" and 4 in FrameRange(None, 5) and 5 not in FrameRange(None, 5)


def test_the_old_inclusive_form_warns_and_keeps_its_meaning(caplog):
    with caplog.at_level(logging.WARNING, logger="hmdo"):
        assert parse_frames("3-8") == FrameRange(3, 9)
    assert "deprecated" in caplog.text and "3:9" in caplog.text


@pytest.mark.parametrize("bad", ["5:2", "x", "1:2:3", "0,3,5", "-1:4", "a:b", "3:3"])
def test_a_bad_range_says_what_was_expected(bad):
    with pytest.raises(ValueError, match="--frames"):
        parse_frames(bad)


def test_a_range_that_selects_nothing_names_the_frames_there_are():
    with pytest.raises(ValueError, match=r"none of the available frames \(0\.\.9\)"):
        FrameRange(12, 14).select(range(10))


@given(st.integers(0, 50), st.integers(1, 50), st.integers(0, 60))
def test_a_range_selects_exactly_its_half_open_interval(a, n, f):
    r = parse_frames(f"{a}:{a + n}")
    assert (f in r) == (a <= f < a + n)
    assert parse_frames(str(r)) == r  # prints back in the syntax it reads


@given(st.text(max_size=12))
def test_any_text_parses_or_fails_with_the_flag_name(text):
    try:
        r = parse_frames(text)
    except ValueError as exc:
        assert str(exc).startswith("--frames")
    else:
        assert r is None or isinstance(r, FrameRange)


def test_counts_are_n_frames_and_the_old_spelling_still_works(tmp_path, caplog):
    rig = tmp_path / "rig.json"
    assert main(["-q", "synth", "rig", "--out", str(rig), "--cameras", "2"]) == 0
    with caplog.at_level(logging.WARNING, logger="hmdo"):
        assert main(["-q", "synth", "render", "--rig", str(rig), "--kind", "tiger", "--frames", "2", "--scale",
                     "0.05", "--out", str(tmp_path / "old")]) == 0
    assert "--frames is deprecated; use --n-frames" in caplog.text
    assert main(["-q", "synth", "render", "--rig", str(rig), "--kind", "tiger", "--n-frames", "2", "--scale",
                 "0.05", "--out", str(tmp_path / "new")]) == 0
    assert sorted(p.name for p in (tmp_path / "old" / "cams" / "cam_00").iterdir()) == \
        sorted(p.name for p in (tmp_path / "new" / "cams" / "cam_00").iterdir())


def test_capture_record_requires_n_frames(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["capture", "record", "--rig", str(tmp_path / "rig.json"), "--trigger", "emulate", "--cameras", "sim",
              "--rate-hz", "30", "--out", str(tmp_path / "s")])
    assert e.value.code == 2 and "--n-frames" in capsys.readouterr().err
