import json

import numpy as np
import pytest

from hmdo_geom.rig import load_rig, rig_to_dict, save_rig
from hmdo_geom.synth.rig import SynthRigOptions, make_rig, workspace_points


def test_rig_round_trip_keeps_order_and_values(tmp_path):
    rig = make_rig(SynthRigOptions(n_cameras=12), seed=7)
    path = save_rig(tmp_path / "rig.json", rig)
    back = load_rig(path)
    assert back.names == [f"cam_{i:02d}" for i in range(12)]  # file order, cam_10 after cam_09
    for a, b in zip(rig, back, strict=True):
        for f in ("K", "dist", "R", "t"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert a.size_wh == b.size_wh and a.serial == b.serial


def _write(tmp_path, d):
    p = tmp_path / "rig.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("mutate, message", [
    (lambda c: c.pop("K"), r"cameras\[1\]\.K: missing field"),
    (lambda c: c.__setitem__("K", [[1, 0, 0], [0, 1, 0]]), r"cameras\[1\]\.K: expected shape \(3, 3\), got \(2, 3\)"),
    (lambda c: c.__setitem__("R", (np.eye(3) * 1.01).tolist()), r"cameras\[1\]\.R: not a rotation"),
    (lambda c: c["K"][0].__setitem__(0, -2300.0), r"cameras\[1\]\.K: focal lengths must be positive"),
    (lambda c: c.__setitem__("t", [0, 0]), r"cameras\[1\]\.t: expected shape \(3,\)"),
    (lambda c: c.__setitem__("dist", [0.1, 0.2, 0.3]), r"cameras\[1\]\.dist: expected"),
    (lambda c: c.__setitem__("size_wh", [2048, -1]), r"cameras\[1\]\.size_wh"),
    (lambda c: c.__setitem__("name", "cam_00"), r"cameras\[1\]\.name: duplicate"),
])
def test_bad_rig_files_name_file_and_field(tmp_path, mutate, message):
    d = rig_to_dict(make_rig(SynthRigOptions(n_cameras=3)))
    mutate(d["cameras"][1])
    p = _write(tmp_path, d)
    with pytest.raises(ValueError, match=message) as exc:
        load_rig(p)
    assert str(p) in str(exc.value)


def test_bad_rig_top_level(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.json"):
        load_rig(tmp_path / "nope.json")
    p = tmp_path / "rig.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_rig(p)
    with pytest.raises(ValueError, match="schema_version"):
        load_rig(_write(tmp_path, {"cameras": []}))
    with pytest.raises(ValueError, match="cameras: expected a non-empty list"):
        load_rig(_write(tmp_path, {"schema_version": 1, "cameras": []}))


def test_paper_rig_sees_the_workspace():
    opts = SynthRigOptions()
    rig = make_rig(opts, seed=0)
    assert len(rig) == 10
    for cam in rig:
        assert cam.size_wh == (2048, 1536)
        assert abs(cam.K[0, 0] - 8.0 / 3.45e-3) / 2319 < 0.01  # 8 mm lens, 3.45 µm pixels
        assert np.all(np.abs(cam.dist[:2]) < 0.2)
    r = np.linalg.norm(rig.centers - np.asarray(opts.workspace_center), axis=1)
    assert np.all((r >= 0.6) & (r <= 0.8))
    assert np.all(rig.centers[:, 2] > opts.workspace_center[2])  # upper hemisphere
    # every point of the 40 cm workspace sphere is inside every image, 5 px from the border
    assert rig.visible(workspace_points(opts, n=4000), margin=5).all()
    az = np.sort(np.arctan2(rig.centers[:, 1], rig.centers[:, 0]))
    gaps = np.diff(np.concatenate([az, az[:1] + 2 * np.pi]))
    assert gaps.max() < np.deg2rad(60)  # spread around, no side left unseen


def test_rig_is_deterministic_by_seed():
    a, b, c = make_rig(seed=1), make_rig(seed=1), make_rig(seed=2)
    np.testing.assert_array_equal(a.centers, b.centers)
    assert not np.allclose(a.centers, c.centers)
