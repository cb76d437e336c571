"""merge_detections: sessions of one rig as one (frames renumbered, nothing shared by accident)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.detect import ImageDetection, SessionDetections, merge_detections


def _session(frames: dict[str, list[int]], size=(64, 48)) -> SessionDetections:
    s = SessionDetections(cameras=sorted(frames))
    for c, fs in frames.items():
        s.size_wh[c] = size
        for f in fs:
            s.views.setdefault(c, {})[f] = ImageDetection(camera=c, frame=f, ids=np.arange(6),
                                                          corners=np.full((6, 2), float(f)), image_size_wh=size)
    return s


def test_frames_follow_one_another_and_keep_their_corners():
    a = _session({"c0": [0, 1, 2], "c1": [1, 2]})
    b = _session({"c0": [0, 4], "c1": [3]})
    m = merge_detections(a, b)
    assert sorted(m.views["c0"]) == [0, 1, 2, 3, 7]
    assert sorted(m.views["c1"]) == [1, 2, 6]
    d = m.views["c0"][7]
    assert d.frame == 7 and np.all(d.corners == 4.0)  # session b's frame 4, its own corners
    # a frame seen together in one session stays together; none of b's frames lands on one of a's
    assert {f for c in m.cameras for f in m.views[c] if f >= 3} == {3, 6, 7}


def test_mismatched_rigs_are_refused():
    with pytest.raises(ValueError, match="cameras"):
        merge_detections(_session({"c0": [0]}), _session({"c1": [0]}))
    with pytest.raises(ValueError, match="images are"):
        merge_detections(_session({"c0": [0]}), _session({"c0": [0]}, size=(32, 24)))
    with pytest.raises(ValueError, match="at least one"):
        merge_detections()
